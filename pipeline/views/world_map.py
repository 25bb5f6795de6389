"""Pictures of a world: a top-down map and first-person frames from a short scripted walk."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map, hazard_split
from l2m.sim.types import FORWARD, LEFT, RIGHT, EnvConfig
from l2m.sim.world import BARREL_RADIUS, GRID_RES, MONSTER_RADIUS, Floor, WorldMap

PX_PER_M = 8  # top-down picture scale
LAVA_BGR = (0, 90, 255)
DECOR_BGR = [(200, 160, 40), (170, 60, 200), (80, 200, 80), (230, 210, 60)]
TURNS_PER_CIRCLE = 24  # 15-degree turns


def top_down(world: WorldMap, monsters: np.ndarray | None = None, path: np.ndarray | None = None) -> np.ndarray:
    """A BGR picture of the map: floors, lava (orange), decor (other colours), walls
    (white), ledges (cyan), barrels (brown), monsters (purple), start (green arrow),
    navigation goal (green ring), and an optional path (yellow)."""
    floor = world.floor
    img = np.full(floor.shape + (3,), 30, np.uint8)
    img[floor >= Floor.ROOM] = (95, 95, 95)
    img[(floor >= Floor.ROOM) & ~world.navigable] = (70, 70, 70)  # too close to walls for the body
    img[floor == Floor.LAVA] = LAVA_BGR
    for k, colour in enumerate(DECOR_BGR):
        img[floor == Floor.DECOR + k] = colour
    scale = PX_PER_M * GRID_RES
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round(x * PX_PER_M)), int(round(y * PX_PER_M))

    for x0, y0, x1, y1 in world.walls:
        cv2.line(img, px(x0, y0), px(x1, y1), (235, 235, 235), 1)
    for x0, y0, x1, y1 in world.ledges:
        cv2.line(img, px(x0, y0), px(x1, y1), (220, 220, 0), 2)
    for bx, by in world.barrels:
        cv2.circle(img, px(bx, by), max(2, int(BARREL_RADIUS * PX_PER_M)), (30, 80, 140), -1)
    for mx, my in world.monster_spawns if monsters is None else monsters:
        cv2.circle(img, px(mx, my), max(2, int(MONSTER_RADIUS * PX_PER_M)), (200, 60, 170), -1)
    if path is not None and len(path) > 1:
        cv2.polylines(img, [np.array([px(x, y) for x, y in path], np.int32)], False, (0, 230, 230), 1)
    sx, sy, sth = world.start
    cv2.arrowedLine(img, px(sx, sy), px(sx + 1.5 * np.cos(sth), sy + 1.5 * np.sin(sth)), (0, 220, 0), 2, tipLength=0.4)
    cv2.circle(img, px(*world.nav_goal), 6, (0, 220, 0), 2)
    return img[::-1].copy()  # world y up


def first_person_strip(world: WorldMap, config: EnvConfig, steps: int = 40, every: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Frames of a scripted walk from the start: look around, face the most open
    direction, walk forward, turn right when bumped. One row of RGB | depth | ground
    truth every ``every`` steps. Returns the BGR strip and the walk's true (x, y) path."""
    env = Env(world, config)
    obs, info = env.reset(seed=0)
    centre = config.height // 2
    openness = []
    for _ in range(TURNS_PER_CIRCLE):
        openness.append(float(np.median(obs.depth[centre])))
        obs, _, info = env.step(LEFT)
    for _ in range(int(np.argmax(openness))):
        obs, _, info = env.step(LEFT)
    rows, path = [], [info.true_pose[:2]]
    bumped = False
    for t in range(steps):
        if t % every == 0:
            rows.append(frame_panel(obs.rgb, obs.depth, info.navigability, config.max_depth))
        obs, feedback, info = env.step(RIGHT if bumped else FORWARD)
        bumped = feedback.bump
        path.append(info.true_pose[:2])
    return np.vstack(rows), np.array(path)


def frame_panel(rgb: np.ndarray, depth: np.ndarray, navigable: np.ndarray, max_depth: float) -> np.ndarray:
    """One BGR row: the RGB frame, the depth (near = bright), and ground truth (green navigable, red not)."""
    d = (255 * (1.0 - np.clip(depth / max_depth, 0, 1)) ** 2).astype(np.uint8)
    depth_bgr = cv2.applyColorMap(d, cv2.COLORMAP_INFERNO)
    gt = np.zeros(rgb.shape, np.uint8)
    gt[navigable] = (0, 200, 0)
    gt[~navigable] = (0, 0, 170)
    panel = np.hstack([cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), depth_bgr, gt])
    return cv2.resize(panel, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)


def view_map(seed: int, out_dir: str | Path, config: EnvConfig = EnvConfig()) -> list[Path]:
    """Write ``map-SEED.png`` (top-down, with the walk's path) and ``walk-SEED.png`` (first-person frames)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    world = generate_map(seed)
    strip, path = first_person_strip(world, config)
    top = top_down(world, path=path)
    label = f"map {seed}: {world.size[0]:.0f} x {world.size[1]:.0f} m, hazard density {world.hazard_density:.3f} ({hazard_split(world)})"
    cv2.putText(top, label, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    paths = [out / f"map-{seed}.png", out / f"walk-{seed}.png"]
    cv2.imwrite(str(paths[0]), top)
    cv2.imwrite(str(paths[1]), strip)
    return paths
