"""The back-projection labeller on synthetic scenes whose every pixel we know.

The scene is a floor plane with a lava strip and one tall wall across the
agent's way, rendered here by intersecting each pixel's ray with the planes (an
independent route from the labeller's lift-and-transform).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from l2m.datasets.encoding import NAVIGABLE, NON_NAVIGABLE, UNKNOWN
from l2m.pipeline.labels.backproject import (
    LabelConfig,
    LabelPoints,
    label_frames,
    label_walk,
    walk_points,
)
from l2m.sim.camera import PinholeCamera, camera_to_world

CAM = PinholeCamera(width=64, height=48)
WALL_X = 6.0  # m, a tall wall across the whole floor at x = WALL_X
LAVA = (3.1, 4.1)  # m, lava covers x in this range (all y)


def render(pose: tuple[float, float, float], wall_x: float = WALL_X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (H, W) [m] (0 above the 3 m wall: no reading), world points (H, W, 3), is-wall mask (H, W)."""
    px, py, th = pose
    tx = CAM.column_tangents().astype(np.float64)[None, :]  # (1, W)
    ty = CAM.row_tangents().astype(np.float64)[:, None]  # (H, 1)
    dx = math.cos(th) + tx * math.sin(th)  # world x per metre of optical depth Z
    dy = math.sin(th) - tx * math.cos(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_floor = np.where(ty > 0, CAM.mount_height / ty, np.inf)
        z_wall = np.where(dx > 0, (wall_x - px) / dx, np.inf)
    z_wall = np.broadcast_to(z_wall, (CAM.height, CAM.width))
    wall = (z_wall < z_floor) & (CAM.mount_height - ty * z_wall <= 3.0)
    z = np.where(wall, z_wall, z_floor)
    seen = np.isfinite(z) & (wall | (ty > 0))
    z = np.where(seen, z, 0.0)
    depth = (z * np.sqrt(1.0 + tx**2)).astype(np.float32)
    points = np.stack([px + z * dx, py + z * dy, np.where(seen, CAM.mount_height - ty * z, np.nan)], axis=-1)
    return depth, points, wall & seen


def straight_walk(n_steps: int, step: float = 0.25) -> np.ndarray:
    return np.array([(i * step, 0.0, 0.0) for i in range(n_steps + 1)])


def reference_labels(depth, poses, points: LabelPoints, config: LabelConfig):
    """Brute force, pixel by pixel semantics, straight from the camera model's lift_image + camera_to_world."""
    labels = np.zeros(depth.shape, np.uint8)
    weights = np.zeros(depth.shape, np.float32)
    for f in range(len(depth)):
        world = camera_to_world(CAM.lift_image(depth[f]), tuple(poses[f]), CAM.mount_height)
        d = np.hypot(world[..., None, 0] - points.xy[:, 0], world[..., None, 1] - points.xy[:, 1])  # (H, W, P)
        inside = (d <= points.radius) & (depth[f] > 0)[..., None]
        z = world[..., 2]
        floor = np.abs(z) <= config.floor_tolerance
        nav = inside & points.navigable & floor[..., None]
        non = inside & ~points.navigable & (z < config.body_height)[..., None]
        d_nav = np.where(nav, d, np.inf).min(axis=-1)
        d_non = np.where(non, d, np.inf).min(axis=-1)
        is_non = np.isfinite(d_non)
        if config.nearest_decides:
            d_pose = np.where(points.navigable, d, np.inf).min(axis=-1)
            is_non &= ~floor | (d_non <= d_pose)
        is_nav = np.isfinite(d_nav) & ~is_non
        labels[f][is_nav] = NAVIGABLE
        labels[f][is_non] = NON_NAVIGABLE
        dist = np.where(is_non, d_non, d_nav)
        weights[f] = np.where(is_non | is_nav, 1.0 / np.maximum(dist, config.min_weight_distance), 0.0)
    return labels, weights


@pytest.mark.parametrize("nearest_decides", [True, False])
def test_fast_labeller_equals_brute_force_on_random_walks(nearest_decides):
    rng = np.random.default_rng(7)
    config = LabelConfig(nearest_decides=nearest_decides)
    for trial in range(3):
        poses = np.column_stack([rng.uniform(-1, 3, 12), rng.uniform(-2, 2, 12), rng.uniform(-math.pi, math.pi, 12)])
        poses[:, :2] += 10.0 * trial  # away from the origin: the grid is relative
        depth = np.stack([render(tuple(p), wall_x=p[0] + rng.uniform(1.0, 8.0))[0] for p in poses])
        depth *= rng.normal(1.0, 0.02, depth.shape).astype(np.float32)
        damage = rng.choice([0.0, 0.0, 4.0, 20.0], size=12)
        bump = rng.random(12) < 0.3
        # Points near the frames' views so that many pixels are labelled.
        points = walk_points(poses, damage, bump, config)
        extra = poses[:, :2] + 2.0 * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        extra_nav = rng.random(len(extra)) < 0.5
        extra_r = np.where(extra_nav, config.navigable_radius, rng.uniform(0.1, 1.0, len(extra)))
        points = LabelPoints(
            xy=np.concatenate([points.xy, extra]),
            radius=np.concatenate([points.radius, extra_r]),
            navigable=np.concatenate([points.navigable, extra_nav]),
        )
        labels, weights = label_frames(depth, poses, CAM, points, config)
        ref_labels, ref_weights = reference_labels(depth, poses, points, config)
        agree = labels == ref_labels
        assert agree.mean() > 0.9999, f"trial {trial}: {np.count_nonzero(~agree)} pixels differ"
        assert (ref_labels != UNKNOWN).sum() > 1000  # the comparison covers many labelled pixels
        both = agree & (labels != UNKNOWN)
        np.testing.assert_allclose(weights[both], ref_weights[both], rtol=1e-4)
        assert np.all(weights[labels == UNKNOWN] == 0)


def lava_walk() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A walk straight along +x across the lava strip, ending in front of the wall (with a bump)."""
    poses = straight_walk(22)[:-1]  # x = 0 .. 5.25; the wall at 6 is 0.75 m beyond the last pose
    poses = np.concatenate([poses, [(5.75, 0.0, 0.0)]])  # the last forward reaches the wall: a bump
    on_lava = (poses[:, 0] >= LAVA[0]) & (poses[:, 0] <= LAVA[1])
    damage = np.where(on_lava, 20.0, 0.0)
    bump = np.zeros(len(poses), bool)
    bump[-1] = True
    depth = np.stack([render(tuple(p))[0] for p in poses])
    return poses, depth, damage, bump


def test_lava_labels_fall_on_lava_and_the_crossed_floor_is_navigable():
    config = LabelConfig()
    poses, depth, damage, bump = lava_walk()
    labels, weights, points = label_walk(depth, poses, damage, bump, CAM, config)
    assert points.num_non_navigable == int((damage > 0).sum()) + 1
    first_hurt = int(np.flatnonzero(damage > 0)[0])
    earlier = slice(0, first_hurt)  # frames before the agent knew anything about the lava
    world = np.stack([render(tuple(p))[1] for p in poses])
    walls = np.stack([render(tuple(p))[2] for p in poses])
    x, y = world[..., 0], world[..., 1]
    on_lava = ~walls & (x >= LAVA[0]) & (x <= LAVA[1])

    non = labels[earlier] == NON_NAVIGABLE
    floor_non = non & ~walls[earlier]
    assert floor_non.sum() > 200, "the lava ahead is labelled in the frames before it"
    assert on_lava[earlier][floor_non].mean() >= 0.9, "non-navigable floor pixels fall on the lava"
    # The lava straight ahead of the path is found: most lava pixels within 0.1 m of the path are labelled.
    core = on_lava[earlier] & (np.abs(y[earlier]) < 0.1) & (x[earlier] > LAVA[0] + 0.1) & (x[earlier] < LAVA[1] - 0.1)
    assert (labels[earlier][core] == NON_NAVIGABLE).mean() > 0.9

    nav = labels == NAVIGABLE
    assert nav.sum() > 1000
    # Only the sliver of lava nearer the last safe pose than the first hurt one can read navigable.
    assert on_lava[nav].mean() < 0.02
    deep_lava = on_lava & (x > LAVA[0] + 0.125) & (x < LAVA[1] - 0.125)
    assert not deep_lava[nav].any(), "no lava pixel beyond half a step from its edge is labelled navigable"
    assert not walls[nav].any(), "no wall pixel is labelled navigable"
    assert np.all(np.abs(y[nav]) <= config.navigable_radius + 1e-6), "navigable pixels lie on the crossed floor"
    assert np.all(x[nav] <= poses[:, 0].max() + config.navigable_radius + 1e-6)
    assert np.all(weights[nav] > 0) and np.all(weights[labels == UNKNOWN] == 0)


def test_walls_are_never_navigable_and_a_bump_labels_the_wall_ahead():
    config = LabelConfig()
    poses, depth, damage, bump = lava_walk()
    labels, _, _ = label_walk(depth, poses, damage, bump, CAM, config)
    world = np.stack([render(tuple(p))[1] for p in poses])
    walls = np.stack([render(tuple(p))[2] for p in poses])
    z = world[..., 2]
    wall_non = (labels == NON_NAVIGABLE) & walls
    assert wall_non.sum() > 20, "the wall the agent bumped into is labelled in earlier frames"
    assert np.all(z[wall_non] < config.body_height), "non-navigable reaches only up to the body's height"
    assert np.all(np.abs(world[..., 1][wall_non]) <= config.bump_radius + 1e-6)
    assert not (labels[walls] == NAVIGABLE).any()
    # A wall right behind the path's end, with no bump: still never navigable.
    poses2 = straight_walk(8)  # ends at x = 2.0, 0.25 m from a wall at 2.25
    depth2 = np.stack([render(tuple(p), wall_x=2.25)[0] for p in poses2])
    walls2 = np.stack([render(tuple(p), wall_x=2.25)[2] for p in poses2])
    labels2, _, _ = label_walk(depth2, poses2, np.zeros(9), np.zeros(9, bool), CAM, config)
    assert (labels2 == NAVIGABLE).sum() > 500
    assert not (labels2[walls2] == NAVIGABLE).any()


def test_non_navigable_wins_and_heights_decide():
    config = LabelConfig(navigable_radius=0.5)
    # Concentric discs: every pixel of the inner one is equally near both centres, a tie.
    points = LabelPoints(
        xy=np.array([[2.0, 0.0], [2.0, 0.0]]), radius=np.array([0.5, 0.3]), navigable=np.array([True, False])
    )
    poses = np.zeros((1, 3))
    # A full floor view, no wall in sight.
    depth = render((0.0, 0.0, 0.0), wall_x=100.0)[0][None]
    world = render((0.0, 0.0, 0.0), wall_x=100.0)[1]
    labels, weights = label_frames(depth, poses, CAM, points, config)
    d = np.hypot(world[..., 0] - 2.0, world[..., 1])
    seen = depth[0] > 0
    assert np.all(labels[0][seen & (d < 0.29)] == NON_NAVIGABLE)
    assert np.all(labels[0][seen & (d > 0.31) & (d < 0.49)] == NAVIGABLE)
    assert np.all(labels[0][seen & (d > 0.51)] == UNKNOWN)
    expected = 1.0 / np.maximum(d, config.min_weight_distance)
    lab = labels[0] != UNKNOWN
    np.testing.assert_allclose(weights[0][lab], expected[lab], rtol=1e-3)
    assert weights[0].max() <= 1.0 / config.min_weight_distance + 1e-3
    # A wall through the disc: below body height it is non-navigable, above it unknown, never navigable.
    depth_w = render((0.0, 0.0, 0.0), wall_x=2.0)[0][None]
    world_w = render((0.0, 0.0, 0.0), wall_x=2.0)[1]
    walls = render((0.0, 0.0, 0.0), wall_x=2.0)[2]
    labels_w, _ = label_frames(depth_w, poses, CAM, points, config)
    inside = walls & (np.abs(world_w[..., 1]) < 0.29)
    assert np.all(labels_w[0][inside & (world_w[..., 2] < config.body_height - 0.01)] == NON_NAVIGABLE)
    assert np.all(labels_w[0][inside & (world_w[..., 2] > config.body_height + 0.01)] == UNKNOWN)
    assert inside.any() and (labels_w[0][walls & (world_w[..., 2] > 0.06)] != NAVIGABLE).all()


def test_missing_depth_is_unknown_and_no_points_label_nothing():
    config = LabelConfig()
    poses = straight_walk(6)
    depth = np.stack([render(tuple(p))[0] for p in poses])
    depth[:, :, : CAM.width // 2] = 0.0
    depth[:, 0, -1] = np.nan
    labels, weights = label_frames(depth, poses, CAM, walk_points(poses, np.zeros(7), np.zeros(7, bool), config), config)
    assert (labels[:, :, CAM.width // 2 :] != UNKNOWN).any()
    assert not (labels[:, :, : CAM.width // 2] != UNKNOWN).any()
    empty = LabelPoints(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))
    labels, weights = label_frames(depth, poses, CAM, empty, config)
    assert not labels.any() and not weights.any()


def test_walk_points_in_the_odometry_frame():
    config = LabelConfig()
    poses = np.array([(1.0, 1.0, 0.0), (1.0, 1.0, math.pi / 2), (1.0, 1.25, math.pi / 2), (1.0, 1.5, math.pi / 2), (1.0, 1.5, math.pi / 2)])
    damage = np.array([0.0, 0.0, 4.0, 20.0, 0.0])
    bump = np.array([False, False, False, False, True])
    pts = walk_points(poses, damage, bump, config)
    nav = pts.xy[pts.navigable]
    # One navigable disc per distinct unhurt position (turning in place repeats one).
    assert sorted(map(tuple, nav.round(6))) == [(1.0, 1.0), (1.0, 1.5)]
    non_r = dict(zip(map(tuple, pts.xy[~pts.navigable].round(6)), pts.radius[~pts.navigable]))
    assert non_r[(1.0, 1.25)] == pytest.approx(config.damage_radius(4.0))
    assert non_r[(1.0, 1.5)] == pytest.approx(config.damage_radius(20.0))
    assert config.damage_radius(20.0) >= 4 * config.damage_radius(4.0), "lava paints a far larger disc than a monster"
    assert (1.0, round(1.5 + config.bump_distance, 6)) in non_r  # the bump lies ahead along the heading


def test_label_config_validates_and_round_trips():
    config = LabelConfig(navigable_radius=0.2)
    assert LabelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="navigable_radius must be > 0.*bump_radius must be > 0"):
        LabelConfig(navigable_radius=0.0, bump_radius=-1.0)
    with pytest.raises(ValueError, match="unknown LabelConfig fields: colour"):
        LabelConfig.from_dict({"colour": 1.0})


@pytest.mark.parametrize("nearest_decides", [True, False])
def test_a_damage_disc_does_not_spread_back_over_floor_the_body_crossed(nearest_decides):
    config = LabelConfig(nearest_decides=nearest_decides)
    # Safe at x = 2.0, hurt (lava, radius 0.6) at x = 2.25: floor at x = 1.9 is nearer the safe pose.
    poses = np.array([(0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (2.25, 0.0, 0.0)])
    points = walk_points(poses, np.array([0.0, 0.0, 20.0]), np.zeros(3, bool), config)
    depth = render((0.0, 0.0, 0.0), wall_x=100.0)[0][None]
    world = render((0.0, 0.0, 0.0), wall_x=100.0)[1]
    labels, _ = label_frames(depth, np.zeros((1, 3)), CAM, points, config)
    x, y = world[..., 0], world[..., 1]
    behind = (depth[0] > 0) & (np.abs(x - 1.9) < 0.05) & (np.abs(y) < 0.1)  # inside both discs, nearer the safe pose
    ahead = (depth[0] > 0) & (np.abs(x - 2.55) < 0.15) & (np.abs(y) < 0.1)
    assert behind.any() and ahead.any()
    assert np.all(labels[0][ahead] == NON_NAVIGABLE)
    assert np.all(labels[0][behind] == (NAVIGABLE if nearest_decides else NON_NAVIGABLE))


def test_a_stuck_agent_jittering_in_place_adds_few_points():
    config = LabelConfig()
    rng = np.random.default_rng(3)
    poses = np.column_stack([5.0 + rng.uniform(-0.01, 0.01, 60), rng.uniform(-0.01, 0.01, 60), np.zeros(60)])
    points = walk_points(poses, np.zeros(60), np.ones(60, bool), config)
    assert points.num_navigable <= 4 and points.num_non_navigable <= 4
