"""Heading from walls: straight segments of the scan, and a filter that holds the heading to the structure."""

from __future__ import annotations

import math

import numpy as np
from l2m.pipeline.nav.heading import HeadingConfig, HeadingFilter, segments, wrap_quarter
from l2m.sim.env import Env
from l2m.sim.rooms import build_room
from l2m.sim.types import LEFT, EnvConfig

CONFIG = HeadingConfig()


def _wall(a, b, n, noise, rng):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a)) + noise * rng.standard_normal((n, 2))


def test_a_corner_gives_two_perpendicular_segments_and_a_barrel_none():
    rng = np.random.default_rng(0)
    corner = np.vstack([_wall((3.0, -1.5), (3.0, 0.0), 30, 0.01, rng), _wall((3.0, 0.0), (1.5, 1.2), 30, 0.01, rng)[1:]])
    angles, lengths = segments(corner, CONFIG)
    assert len(angles) == 2 and np.all(lengths > 1.0)
    wanted = sorted(wrap_quarter(np.array([math.pi / 2, math.atan2(1.2, -1.5)])))
    assert np.allclose(sorted(wrap_quarter(angles)), wanted, atol=math.radians(1.0))
    arc = np.stack([2.0 + 0.3 * np.cos(np.linspace(-1.5, 1.5, 40)), 0.3 * np.sin(np.linspace(-1.5, 1.5, 40))], axis=1)
    assert len(segments(arc, CONFIG)[0]) == 0  # round things are never straight enough to vote


def test_a_turned_estimate_is_pulled_back_to_the_walls():
    env = Env(build_room(6, 5, start=(3.5, 2.0, 0.3)), EnvConfig(width=96, height=72, monsters=False, odom_noise=0.0))
    obs, info = env.reset(seed=1)
    heading = HeadingFilter()
    assert heading.correct(obs.depth, env.camera, info.true_pose) == info.true_pose  # the first walls set the structure
    assert abs(wrap_quarter(heading.structure)) < math.radians(0.5)  # the room's walls are along the axes
    error = math.radians(3.0)
    heading.covariance[0, 0] = error**2  # the estimate is told it may be a few degrees off, and it is
    for _ in range(12):  # turning in place: exact odometry keeps the error, only the walls can remove it
        obs, _, info = env.step(LEFT)
        heading.predict(math.radians(15.0))
        estimate = heading.correct(obs.depth, env.camera, (*info.true_pose[:2], info.true_pose[2] + error))
        error = math.remainder(estimate[2] - info.true_pose[2], math.tau)
    assert abs(error) < math.radians(0.5), math.degrees(error)


def test_surfaces_off_the_structure_do_not_move_the_heading():
    heading = HeadingFilter()
    pose = (0.0, 0.0, 0.0)
    heading.update(np.array([0.0, math.pi / 2]), np.array([2.0, 1.5]), pose)  # the structure: along the axes
    heading.covariance[0, 0] = math.radians(2.0) ** 2
    assert heading.update(np.array([math.radians(20.0), math.radians(-30.0)]), np.array([3.0, 3.0]), pose) == pose
    moved = heading.update(np.array([math.radians(1.0)]), np.array([2.0]), pose)
    assert -math.radians(1.0) < moved[2] < -math.radians(0.5)  # a wall 1 degree off: the heading was most of that off
