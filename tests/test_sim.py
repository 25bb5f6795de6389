"""The world: camera model, renderer, physics, damage, determinism, map generation."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from l2m.sim.camera import PinholeCamera, camera_to_world, world_to_camera
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map, hazard_split
from l2m.sim.maps import TEST_SEEDS, MapSpecError, parse_map_spec
from l2m.sim.rooms import WALL_MARGIN, build_room
from l2m.sim.types import FORWARD, LEFT, EnvConfig
from l2m.sim.world import LAVA_DAMAGE, MONSTER_DAMAGE

ROOT = Path(__file__).resolve().parents[1]
QUIET = EnvConfig(width=64, height=48, depth_noise=0.0, odom_noise=0.0)


def test_camera_round_trip_within_a_centimetre():
    cam = PinholeCamera(96, 72)
    rng = np.random.default_rng(0)
    pose = (3.0, -2.0, 0.7)
    # world points spread over the view: 1-25 m ahead, across the image, floor to 2 m up
    fwd = rng.uniform(1.0, 25.0, 200)
    lat = rng.uniform(-0.5, 0.5, 200) * fwd
    z = rng.uniform(0.0, 2.0, 200)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    world = np.stack([pose[0] + fwd * c + lat * s, pose[1] + fwd * s - lat * c, z], axis=1)
    u, v, depth = cam.project(world_to_camera(world, pose, cam.mount_height))
    back = camera_to_world(cam.lift(u, v, depth), pose, cam.mount_height)
    assert np.abs(back - world).max() < 0.01
    assert np.allclose(depth, np.hypot(fwd, lat))  # depth is the horizontal range


def test_intrinsics_match_the_field_of_view():
    cam = PinholeCamera(96, 72, hfov_deg=60.0)
    assert math.isclose(2 * math.degrees(math.atan(cam.cx / cam.fx)), 60.0)
    assert cam.K[0, 0] == cam.fx and cam.K[1, 2] == cam.cy
    assert cam.P.shape == (3, 4)


def _ray_range_to_walls(world, pose, camera):
    """Independent check: for each column ray, the horizontal range to the nearest wall segment."""
    x, y, th = pose
    out = []
    for t in camera.column_tangents():
        ang = th - math.atan(t)  # columns to the right turn clockwise
        dx, dy = math.cos(ang), math.sin(ang)
        best = math.inf
        for x0, y0, x1, y1 in world.walls:
            ex, ey = x1 - x0, y1 - y0
            den = dx * ey - dy * ex
            if abs(den) < 1e-12:
                continue
            r = ((x0 - x) * ey - (y0 - y) * ex) / den
            s = ((x0 - x) * dy - (y0 - y) * dx) / den
            if r > 0 and 0 <= s <= 1:
                best = min(best, r)
        out.append(best)
    return np.array(out)


def test_centre_scanline_sees_walls_not_barrels():
    # A barrel 3 m straight ahead, a wall 7 m ahead.
    world = build_room(8, 6, start=(0.5, 3, 0.0), barrels=[(3.5, 3.0)])
    env = Env(world, QUIET)
    obs, info = env.reset(seed=0)
    cam = env.camera
    expected = _ray_range_to_walls(world, info.true_pose, cam)
    scan = obs.depth[cam.scanline_row]
    assert np.allclose(scan, expected, atol=0.02), "centre scanline must see the wall, not the barrel"
    # Lower rows of the middle columns see the barrel's front, 2.7 m away (its top is 0.1 m below the camera).
    top, bottom = (int(cam.cy + cam.fy * dz / 2.7) for dz in (0.1, cam.mount_height))
    barrel = np.s_[top + 1 : bottom - 1, cam.width // 2 - 1 : cam.width // 2 + 1]
    assert np.allclose(obs.depth[barrel], 2.7, atol=0.05), "the barrel must show in the lower rows"
    assert not info.navigability[barrel].any()


def test_far_walls_take_the_darkest_shade():
    # The far wall is 39 m away, past the 30 m depth cap: every pixel of it has the darkest shade.
    world = build_room(40, 6, start=(0.5, 3, 0.0))
    env = Env(world, QUIET)
    obs, _ = env.reset(seed=0)
    cam = env.camera
    far = obs.rgb[cam.scanline_row, cam.width // 2 - 2 : cam.width // 2 + 2]
    darkest = {tuple(c) for c in world.palette[-1]}
    assert np.allclose(obs.depth[cam.scanline_row, cam.width // 2], env.config.max_depth)
    assert all(tuple(px) in darkest for px in far)


def _walk_forward(env, steps):
    bumps, damage = [], []
    for _ in range(steps):
        _, fb, info = env.step(FORWARD)
        bumps.append(fb.bump)
        damage.append(fb.damage)
    return bumps, damage, info


@pytest.mark.parametrize(
    "obstacle",
    [
        {},  # the east wall
        {"barrels": [(4.0, 3.0)]},
        {"ledges": [(4.0, 1.0, 4.2, 5.0)]},
    ],
    ids=["wall", "barrel", "ledge"],
)
def test_forward_into_an_obstacle_stops_and_bumps(obstacle):
    world = build_room(6, 6, start=(1.0, 3.0, 0.0), **obstacle)
    env = Env(world, QUIET)
    env.reset(seed=0)
    bumps, _, info = _walk_forward(env, 30)
    x = info.true_pose[0] - WALL_MARGIN
    limit = {"wall": 6.0, "barrel": 4.0 - 0.3, "ledge": 4.0}[("barrel" if "barrels" in obstacle else "ledge" if "ledges" in obstacle else "wall")]
    assert x < limit - 0.2, f"agent passed the obstacle: x = {x:.2f}"
    assert bumps[-1] and sum(bumps[-5:]) >= 4, "walking into it must report bumps"
    assert not any(bumps[:3]), "free steps are not bumps"


def test_walls_let_the_agent_slide():
    world = build_room(6, 6, start=(1.0, 1.0, math.radians(80)))
    env = Env(world, QUIET)
    env.reset(seed=0)
    _walk_forward(env, 40)
    _, _, info = _walk_forward(env, 1)
    # heading almost straight into the north wall: it slides east along it
    assert info.true_pose[1] > WALL_MARGIN + 5.5
    assert info.true_pose[0] > WALL_MARGIN + 1.4


def test_lava_and_monster_damage():
    world = build_room(6, 6, start=(1.0, 3.0, 0.0), lava=[(2.0, 2.0, 4.0, 4.0)])
    env = Env(world, QUIET)
    env.reset(seed=0)
    _, damage, info = _walk_forward(env, 8)
    assert LAVA_DAMAGE in damage
    assert info.damage_source in ("", "lava")

    world = build_room(6, 6, start=(1.0, 3.0, 0.0), monsters=[(2.0, 3.0)])
    env = Env(world, QUIET)
    env.reset(seed=0)
    hits = []
    for _ in range(10):
        _, fb, info = env.step(LEFT)  # stand still: the monster comes
        hits.append(fb.damage)
    assert MONSTER_DAMAGE in hits and info.damage_source == "monster"
    assert env.step(LEFT)[1].health < 100.0


def test_same_seed_same_bytes_and_different_seeds_differ():
    def frames(map_seed, env_seed):
        env = Env(generate_map(map_seed), EnvConfig(width=64, height=48))
        obs, _ = env.reset(seed=env_seed, options={"random_start": True})
        out = [obs.rgb.tobytes() + obs.depth.tobytes()]
        for a in [0, 0, 1, 0, 2, 0, 0]:
            obs, _, _ = env.step(a)
            out.append(obs.rgb.tobytes() + obs.depth.tobytes())
        return out

    assert frames(5, 1) == frames(5, 1)
    assert frames(5, 1) != frames(5, 2)
    a, b = generate_map(5), generate_map(6)
    assert a.floor.shape != b.floor.shape or not np.array_equal(a.floor, b.floor)
    assert np.array_equal(generate_map(5).walls, a.walls)


def test_reset_forgets_the_previous_episode():
    world = generate_map(1)

    def walk(env):
        obs, _ = env.reset(seed=3, options={"random_start": True})
        out = [obs.depth.tobytes()]
        for a in [0] * 12 + [1, 0, 0]:
            obs, _, _ = env.step(a)
            out.append(obs.depth.tobytes())
        return out

    fresh = walk(Env(world, EnvConfig(width=64, height=48)))
    used = Env(world, EnvConfig(width=64, height=48))
    used.reset(seed=99)
    for a in [0] * 40:
        used.step(a)
    assert walk(used) == fresh


@pytest.mark.parametrize("seed", [0, 7, 1003])
def test_rooms_are_connected(seed):
    import cv2

    world = generate_map(seed)
    n, labels = cv2.connectedComponents(world.passable.astype(np.uint8), connectivity=8)
    iy, ix = world.cell_of(world.start[0], world.start[1])
    mine = labels == labels[iy, ix]
    assert mine.sum() >= 0.95 * world.passable.sum(), "the start must reach (almost) all passable floor"
    gy, gx = world.cell_of(*world.nav_goal)
    assert mine[gy, gx], "the navigation goal must be reachable"


def test_map_sizes_and_hazard_splits():
    sizes = [generate_map(s).size for s in (0, 1, 2)]
    assert all(40 <= w <= 80 and 40 <= h <= 80 for w, h in sizes)
    splits = {hazard_split(generate_map(s)) for s in TEST_SEEDS}
    assert splits == {"dense", "sparse"}


def test_ground_truth_mask():
    world = build_room(8, 6, start=(0.5, 3.0, 0.0), lava=[(3.0, 2.0, 5.0, 4.0)], barrels=[(6.5, 1.0)])
    env = Env(world, EnvConfig(width=96, height=72, depth_noise=0.0))
    _, info = env.reset(seed=0)
    cam = env.camera
    nav = info.navigability
    # the floor right in front of the agent (bottom rows, 1.2-2 m ahead) is open and safe
    assert nav[-4:, cam.width // 2 - 4 : cam.width // 2 + 4].all()
    # lava 2.5-4.5 m ahead, straight on: not navigable (rows where the floor is ~3.5 m away)
    row = int(cam.cy + cam.fy * cam.mount_height / 3.5)
    assert not nav[row, cam.width // 2 - 2 : cam.width // 2 + 2].any()
    # walls are never navigable
    assert not nav[: cam.scanline_row + 1].any()


def test_bad_map_specs():
    assert parse_map_spec("3-5") == [3, 4, 5]
    assert parse_map_spec("1,4") == [1, 4]
    assert len(parse_map_spec("train")) == 60 and parse_map_spec("test")[0] == 1000
    for bad in ["7-3", "foo", "1,,2", ""]:
        with pytest.raises(MapSpecError):
            parse_map_spec(bad)


@pytest.mark.parametrize("spec", ["7-3", "foo"])
def test_cli_rejects_a_bad_map_spec_in_one_line(spec, tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "view", "--maps", spec, "--out", str(tmp_path)], capture_output=True, text=True)
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and spec in lines[0]


def test_view_writes_pictures(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "view", "--maps", "1000", "--out", str(tmp_path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "map-1000.png").stat().st_size > 1000
    assert (tmp_path / "walk-1000.png").stat().st_size > 1000
