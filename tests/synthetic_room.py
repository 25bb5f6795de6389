"""A tiny analytic world for the navigation-stack tests: a box room, tall boxes inside, lava rectangles.

Depth is exact (no noise) and uses the same camera model as the real renderer:
each column's ray is intersected with the wall segments, floor pixels read the
horizontal range to the floor. The agent is a disc that moves 0.25 m per
forward unless that would touch a wall (a bump, no motion) and turns 15 degrees;
odometry is exact. Lava deals 20 damage per step with the agent's centre on it.
The per-pixel navigability (the test oracle's perfect mask) is "floor, not lava".
"""

from __future__ import annotations

import math

import numpy as np
from l2m.sim.camera import PinholeCamera, camera_to_world
from l2m.sim.types import FORWARD, LEFT, Feedback, Observation

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1 [m]


def _box_segments(r: Rect) -> list[tuple[float, float, float, float]]:
    x0, y0, x1, y1 = r
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


class SyntheticRoom:
    def __init__(
        self,
        size: tuple[float, float] = (8.0, 6.0),
        boxes: tuple[Rect, ...] = (),
        lava: tuple[Rect, ...] = (),
        camera: PinholeCamera = PinholeCamera(width=64, height=48),
        start: tuple[float, float, float] = (1.0, 1.0, 0.0),
        radius: float = 0.25,
    ) -> None:
        self.size = size
        self.boxes = boxes
        self.lava = lava
        self.camera = camera
        self.start = start
        self.radius = radius
        segs = _box_segments((0.0, 0.0, size[0], size[1]))
        for b in boxes:
            segs += _box_segments(b)
        self.segments = np.asarray(segs, dtype=np.float64)  # (S, 4)
        self.reset()

    def reset(self) -> Observation:
        self.pose = tuple(float(v) for v in self.start)
        self.health = 100.0
        self.damage_total = 0.0
        return self.observe()

    def wall_range(self, pose) -> np.ndarray:
        """(W,) horizontal range along each column's ray to the nearest wall segment."""
        cam = self.camera
        ang = pose[2] - np.arctan(cam.column_tangents().astype(np.float64))  # right of the axis = clockwise
        d = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (W, 2)
        p = np.array(pose[:2])
        a = self.segments[:, :2]
        e = self.segments[:, 2:] - a  # (S, 2)
        denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (W, S)
        w = a[None] - p[None, None]  # (1, S, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom
            s = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / denom
        ok = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= 0) & (s <= 1)
        return np.where(ok, t, np.inf).min(axis=1)

    def depth(self, pose) -> np.ndarray:
        cam = self.camera
        tx = cam.column_tangents().astype(np.float64)
        ty = cam.row_tangents().astype(np.float64)
        wall = np.broadcast_to(self.wall_range(pose)[None, :], (cam.height, cam.width))
        with np.errstate(divide="ignore"):
            floor = np.where(ty[:, None] > 0, cam.mount_height / ty[:, None] * np.sqrt(1 + tx[None, :] ** 2), np.inf)
        return np.minimum(wall, floor).astype(np.float32)

    def in_lava(self, x: float, y: float) -> bool:
        return any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in self.lava)

    def navigability(self) -> np.ndarray:
        """(H, W) bool ground truth of the current view: floor pixels not on lava (the perfect mask)."""
        depth = self.depth(self.pose).astype(np.float64)
        pts = camera_to_world(self.camera.lift_image(depth), self.pose, self.camera.mount_height)
        floor = np.abs(pts[..., 2]) < 0.05
        lava = np.zeros(depth.shape, dtype=bool)
        for x0, y0, x1, y1 in self.lava:
            lava |= (pts[..., 0] >= x0) & (pts[..., 0] <= x1) & (pts[..., 1] >= y0) & (pts[..., 1] <= y1)
        return floor & ~lava

    def observe(self) -> Observation:
        rgb = np.zeros((self.camera.height, self.camera.width, 3), dtype=np.uint8)
        return Observation(rgb=rgb, depth=self.depth(self.pose), odometry=self.pose)

    def clearance(self, x: float, y: float) -> float:
        a = self.segments[:, :2]
        e = self.segments[:, 2:] - a
        p = np.array([x, y])
        t = np.clip(((p - a) * e).sum(1) / (e * e).sum(1), 0, 1)
        return float(np.hypot(*(a + t[:, None] * e - p).T).min())

    def inside_box(self, x: float, y: float) -> bool:
        return any(x0 < x < x1 and y0 < y < y1 for x0, y0, x1, y1 in self.boxes)

    def step(self, action: int) -> tuple[Observation, Feedback]:
        x, y, th = self.pose
        bump = False
        if action == FORWARD:
            nx, ny = x + 0.25 * math.cos(th), y + 0.25 * math.sin(th)
            if self.clearance(nx, ny) < self.radius or self.inside_box(nx, ny):
                bump = True
            else:
                x, y = nx, ny
        else:
            th = (th + (math.radians(15) if action == LEFT else -math.radians(15)) + math.pi) % (2 * math.pi) - math.pi
        self.pose = (x, y, th)
        damage = 20.0 if self.in_lava(x, y) else 0.0
        self.damage_total += damage
        self.health -= damage
        return self.observe(), Feedback(damage=damage, bump=bump, health=self.health)


def run_episode(room: SyntheticRoom, agent, steps: int, goal=None, stop_at=None, stop_radius: float = 0.5):
    """Drive ``agent`` in ``room`` for ``steps`` (or until the true pose is within ``stop_radius`` of ``stop_at``)."""
    obs = room.reset()
    agent.reset(room.camera, obs.odometry, goal)
    feedback = None
    for _ in range(steps):
        action = agent.act(obs, feedback)
        obs, feedback = room.step(action)
        if stop_at is not None and math.hypot(room.pose[0] - stop_at[0], room.pose[1] - stop_at[1]) <= stop_radius:
            break
    return room.pose
