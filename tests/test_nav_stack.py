"""The navigation stack's robotics fixes on hand-built rooms: bumper and damage layers, moving margins,
blocked goals, forward-only following, a map that grows, the depth baseline, and arriving for real."""

from __future__ import annotations

import math

import numpy as np
from l2m.pipeline.evaluation.protocol import relative_goal
from l2m.pipeline.nav.agents import make_agent
from l2m.pipeline.nav.layers import LayerConfig, mark_bump, mark_damage
from l2m.pipeline.nav.locomotion import LocomotionConfig, PathFollower
from l2m.pipeline.nav.mapping import GlobalMap, MapConfig, depth_obstacles
from l2m.pipeline.nav.planning import PlannerConfig, plan_path, plan_toward
from l2m.sim.env import Env
from l2m.sim.rooms import build_room
from l2m.sim.types import FORWARD, LEFT, EnvConfig, Feedback

ENV = EnvConfig(width=64, height=48, monsters=False)


def drive(world, name: str, steps: int, env_config: EnvConfig = ENV, seed: int = 0):
    """Run a navigation agent until its own estimate says it arrived (it then turns in place) or ``steps``."""
    env = Env(world, env_config)
    agent = make_agent(name, seed=seed)
    obs, info = env.reset(seed=seed)
    agent.reset(env.camera, obs.odometry, relative_goal(world.start, world.nav_goal))
    feedback, bumps, travelled = None, [], 0.0
    for _ in range(steps):
        if math.hypot(agent.goal[0] - agent.pose[0], agent.goal[1] - agent.pose[1]) <= agent.config.goal_tolerance:
            break  # the agent believes it is there: this is where it stops
        before = info.true_pose
        obs, feedback, info = env.step(agent.act(obs, feedback))
        travelled += math.hypot(info.true_pose[0] - before[0], info.true_pose[1] - before[1])
        if feedback.bump:
            bumps.append(info.true_pose[:2])
    return agent, info, bumps, travelled


def test_a_barrel_bumped_once_is_never_driven_into_again():
    world = build_room(10, 5, start=(1.0, 2.5, 0.0), goal=(9.0, 2.5), barrels=[(5.0, 2.5)])
    agent, info, bumps, _ = drive(world, "nav", 300)
    assert len(bumps) == 1  # below the scanline: the first contact is how it learns the barrel is there
    assert math.hypot(info.true_pose[0] - world.nav_goal[0], info.true_pose[1] - world.nav_goal[1]) <= 0.5
    assert agent.map.bumped.any()  # remembered as lethal in the bumper layer


def test_with_odometry_noise_the_agent_stops_within_0_3_m_of_the_goal_after_a_30_m_path():
    # A long hall with staggered wall stubs: the path weaves 28 m along and across it.
    stubs = [(x, 0.0, x + 0.5, 3.5) for x in (5.0, 15.0, 25.0)] + [(x, 2.5, x + 0.5, 6.0) for x in (10.0, 20.0)]
    world = build_room(30, 6, start=(1.0, 1.0, 0.0), goal=(29.0, 5.0), pillars=stubs)
    noisy = EnvConfig(width=64, height=48, monsters=False, odom_noise=0.02, depth_noise=0.02)
    misses = []
    for seed in range(4):  # every noise seed, not a lucky one
        _, info, _, travelled = drive(world, "nav", 600, noisy, seed)
        assert travelled >= 30.0
        misses.append(math.hypot(info.true_pose[0] - world.nav_goal[0], info.true_pose[1] - world.nav_goal[1]))
    assert max(misses) <= 0.3, misses


def test_bumper_marks_are_lethal_and_damage_costs_fade():
    layers = LayerConfig(damage_decay=10.0)
    gmap = GlobalMap(MapConfig(size_cells=64, layers=layers), (4.0, 4.0))
    gmap.known[:, :] = True  # seen floor, cost 1
    mark_bump(gmap, (4.0, 4.0, 0.0), layers)
    cost = gmap.cost_map()
    ahead = tuple(gmap.grid.to_cell(np.array([4.0 + layers.body_radius + 0.06, 4.0])))
    assert np.isinf(cost[ahead]) and np.isfinite(cost[tuple(gmap.grid.to_cell(np.array([3.7, 4.0])))])
    mark_damage(gmap, (2.0, 2.0, 0.0), layers)
    here = tuple(gmap.grid.to_cell(np.array([2.0, 2.0])))
    fresh = gmap.cost_map()[here]
    assert fresh >= 1.0 + 0.9 * layers.damage_cost
    gmap.step += 30  # three time constants later
    gmap.changed()
    assert 1.0 < gmap.cost_map()[here] < 1.0 + 0.06 * layers.damage_cost


def test_something_that_moves_gets_a_wider_margin_than_a_wall():
    gmap = GlobalMap(MapConfig(size_cells=96), (6.0, 6.0))
    gmap.known[:, :] = True  # all seen free
    ego_cells = np.zeros((96, 96), bool)
    ego_cells[48, 48] = True  # an obstacle appears on free floor: something moved there
    from l2m.pipeline.nav.mapping import EgoMap

    gmap.update(EgoMap(0, 0, ~ego_cells, ego_cells, None))
    cost = gmap.cost_map()
    margin = MapConfig().layers.moving_margin / 0.125
    assert cost[48, 48 + int(margin * 0.5)] > 5.0  # half the margin away: still dear
    assert cost[48, 48 + int(margin) + 2] == 1.0
    # A wall seen where the map already had one is not something moving.
    gmap2 = GlobalMap(MapConfig(size_cells=96), (6.0, 6.0))
    gmap2.known[:, :] = True
    gmap2.occupancy[:, 47:50] = 1.0
    gmap2.update(EgoMap(0, 0, ~ego_cells, ego_cells, None))
    assert (gmap2.moving_step < 0).all()


def test_a_thing_seen_moving_is_forgotten_once_out_of_sight_and_a_wall_in_view_is_not():
    from l2m.pipeline.nav.mapping import EgoMap

    layers = MapConfig().layers
    gmap = GlobalMap(MapConfig(size_cells=96), (6.0, 6.0))
    gmap.known[:, :] = True  # all seen free
    seen = np.zeros((96, 96), bool)
    seen[48, 50] = seen[48, 44] = True  # two obstacles appear near the agent (the window's centre) ...
    far = np.zeros((96, 96), bool)
    far[48, 48 + int(layers.moving_range / 0.125) + 4] = True  # ... and one beyond moving_range
    gmap.update(EgoMap(0, 0, ~(seen | far), seen | far, None))
    assert gmap.moving_step[48, 50] == gmap.moving_step[48, 44] == 0 and gmap.moving_step[far] < 0
    # From now on the camera sees only (48, 44): the thing at (48, 50) is out of sight.
    still = np.zeros((96, 96), bool)
    still[48, 44] = True
    for _ in range(layers.moving_forget + 10):
        gmap.update(EgoMap(0, 0, np.zeros((96, 96), bool), still, None))
    cost = gmap.cost_map()
    assert np.isfinite(cost[48, 50]) and gmap.moving_step[48, 50] < 0  # walked off: floor again
    assert np.isinf(cost[48, 44])  # seen all along: kept
    assert np.isinf(cost[far])  # never taken for a moving thing: a wall, kept


def test_a_stop_that_hurt_is_not_remembered_as_a_static_obstacle():
    world = build_room(10, 5, start=(1.0, 2.5, 0.0), goal=(9.0, 2.5))
    env = Env(world, ENV)
    for damage, marked in ((4.0, False), (0.0, True)):
        agent = make_agent("nav")
        obs, _ = env.reset(seed=0)
        agent.reset(env.camera, obs.odometry, relative_goal(world.start, world.nav_goal))
        action, feedback = agent.act(obs, None), Feedback(0.0, False, 100.0)
        while action != FORWARD:  # the goal is straight ahead, the way clear: it turns onto its path, then drives
            obs, feedback, _ = env.step(action)
            action = agent.act(obs, feedback)
        agent.act(obs, Feedback(damage=damage, bump=True, health=feedback.health - damage))
        # A hurt stop was a monster on the body's flank (lava does not stop a body); an unhurt one, a barrel.
        assert agent.map.bumped.any() == marked


def test_a_blocked_goal_is_approached_as_close_as_the_map_allows():
    cost = np.ones((40, 40), np.float32)
    cost[10:30, 28] = np.inf  # a wall with the goal inside it ...
    cost[20, 30:] = np.inf
    cost[18:23, 28:40] = np.inf  # ... and the goal cell itself an obstacle
    goal = (20, 34)
    assert plan_path(cost, (20, 5), goal, 0.125) is None
    plan = plan_toward(cost, (20, 5), goal, 0.125, PlannerConfig())
    assert plan is not None
    end = plan.cells[-1]
    assert np.isfinite(cost[tuple(end)])
    # No reachable cell is nearer the goal than where the plan ends, by more than the body's inflation.
    assert math.hypot(*(end - np.array(goal))) <= math.hypot(34 - 27, 0) + PlannerConfig().inflation_radius / 0.125 + 1


def test_the_follower_goes_around_a_u_shaped_detour_instead_of_cutting_across():
    # Up 2 m, across 1 m, and back down: the end of the U is as near the start as its middle is.
    up = np.stack([np.zeros(17), np.linspace(0.0, 2.0, 17)], axis=1)
    across = np.stack([np.linspace(0.0, 1.0, 9), np.full(9, 2.0)], axis=1)[1:]
    down = np.stack([np.full(17, 1.0), np.linspace(2.0, 0.0, 17)], axis=1)[1:]
    path = np.vstack([up, across, down])
    follower = PathFollower(LocomotionConfig(search_ahead=1.0), seed=0)
    follower.set_path(path)
    follower.feel(None)
    follower.act((0.0, 0.0, math.pi / 2))
    # Standing at the start, the far leg of the U is 1 m away; the follower still aims up the near leg.
    action = follower.act((0.0, 0.2, math.pi / 2))
    assert action == FORWARD and follower.progress < len(up)


def test_a_flight_from_damage_is_not_swallowed_at_the_goal():
    world = build_room(6, 4, start=(1.0, 2.0, 0.0), goal=(1.1, 2.0))
    env = Env(world, ENV)
    agent = make_agent("nav", seed=0)
    obs, _ = env.reset(seed=0)
    agent.reset(env.camera, obs.odometry, relative_goal(world.start, world.nav_goal))
    assert agent.act(obs, None) == LEFT  # at the goal: hold by turning
    assert agent.act(obs, Feedback(damage=4.0, bump=False, health=96.0)) == FORWARD  # hurt while turning: flee


def test_the_map_grows_to_cover_a_walk_far_from_the_start():
    gmap = GlobalMap(MapConfig(size_cells=64, grow_cells=32), (0.0, 0.0))  # 8 m wide at first
    gmap.known[32, 32] = True
    far = (30.0, -25.0)
    gmap.cover(far, 10.0)
    cell = gmap.grid.to_cell(np.array(far))
    assert gmap.grid.contains(cell) and gmap.grid.contains(gmap.grid.to_cell(np.array([far[0] + 10, far[1] - 10])))
    assert gmap.known[tuple(gmap.grid.to_cell(np.array([0.0625, 0.0625])))]  # what was known stays where it was
    assert gmap.known.sum() == 1 and all(getattr(gmap, n).shape == gmap.grid.shape for n in GlobalMap.LAYERS)


def test_depth_obstacles_see_the_barrel_the_scanline_misses():
    world = build_room(8, 4, start=(1.0, 2.0, 0.0), barrels=[(3.0, 2.0)])
    env = Env(world, EnvConfig(width=96, height=72, monsters=False, depth_noise=0.0))
    obs, info = env.reset(seed=0)
    gmap = GlobalMap(MapConfig(), info.true_pose[:2])
    window = gmap.grid.window(info.true_pose[:2], 10.0)
    marked = depth_obstacles(obs.depth, info.true_pose, env.camera, gmap.grid, MapConfig(), window)
    rows, cols = np.nonzero(marked)
    xy = gmap.grid.to_world(np.stack([rows + window[0], cols + window[1]], axis=1))
    barrel = world.barrels[0]
    assert len(xy) and np.hypot(*(xy - barrel).T).min() <= 0.35  # on the barrel's near face
    on_barrel = np.hypot(*(xy - barrel).T) <= 0.5
    inside = (xy[:, 0] > 1.125) & (xy[:, 0] < 8.875) & (xy[:, 1] > 1.125) & (xy[:, 1] < 4.875)
    assert np.all(on_barrel | ~inside)  # the rest is the walls' foot: no floor in the room is an obstacle
    scanline = GlobalMap(MapConfig(), info.true_pose[:2])
    scanline.integrate(obs.depth, info.true_pose, env.camera)
    near = scanline.grid.window(tuple(barrel), 0.4)
    assert not scanline.obstacles()[near[0] : near[2], near[1] : near[3]].any()


def test_a_window_of_the_cost_map_is_the_same_as_the_whole_map_cut_there():
    rng = np.random.default_rng(0)
    gmap = GlobalMap(MapConfig(size_cells=96), (6.0, 6.0))
    gmap.known[10:80, 5:90] = True
    gmap.occupancy[:] = (rng.random((96, 96)) < 0.05).astype(np.float32)
    gmap.hazard_known[20:60, 20:60] = True
    gmap.hazard[:] = rng.random((96, 96)).astype(np.float32)
    gmap.moving_step[40:42, 50:52] = 0.0
    gmap.step = 5
    mark_bump(gmap, (3.0, 3.0, 0.5), gmap.config.layers)
    mark_damage(gmap, (5.0, 7.0, 0.0), gmap.config.layers)
    window = gmap.cost_window(15, 30, 60, 70)
    whole = gmap.cost_map()
    assert np.array_equal(window, whole[15:60, 30:70])
    gmap.changed()
    assert np.array_equal(gmap.cost_window(-5, 90, 20, 120), whole[0:20, 90:96])  # clipped to the grid


class _GoalWithPath:
    """A stand-in explorer: one goal at a time, whose path from wherever the agent is has a length set by the test
    (along +x and -x in turn, so the agent stays in the middle of the room and never bumps)."""

    def __init__(self, length_cells) -> None:
        self.length_cells = length_cells  # plans so far -> path length [cells]
        self.goal, self.plans, self.rejected_at = (9.0, 9.0), 0, []
        self.agent = None

    def reject_goal(self) -> None:
        self.rejected_at.append(self.agent.steps)
        self.goal = None

    def plan(self, gmap, position):
        from l2m.pipeline.nav.planning import Plan

        if self.goal is None:
            self.goal = (9.0, 9.0 + len(self.rejected_at))  # a new goal
        start = gmap.grid.to_cell(np.asarray(position))
        n = self.length_cells(self.plans)
        cells = start + np.stack([np.zeros(n + 1), np.arange(n + 1) * (-1) ** self.plans], axis=1).astype(np.int64)
        self.plans += 1
        return Plan(cells, float(n), cells.astype(np.float64))


def test_an_exploration_goal_whose_path_never_shortens_is_given_up_and_one_that_shortens_is_kept():
    from synthetic_room import SyntheticRoom

    config = make_agent("frontier").config
    for shrinking in (False, True):
        agent = make_agent("frontier", seed=0)
        explorer = _GoalWithPath(lambda k: max(48 - k, 1) if shrinking else 48)  # 6 m, or one cell shorter a plan
        room = SyntheticRoom(size=(16.0, 12.0), start=(8.0, 6.0, 0.0))
        obs = room.reset()
        agent.reset(room.camera, obs.odometry)
        agent.explorer = explorer
        explorer.agent = agent
        feedback = None
        for _ in range(300):
            obs, feedback = room.step(agent.act(obs, feedback))
        if shrinking:  # 0.5 m shorter every 4 plans, well within the timeout
            assert explorer.rejected_at == []
        else:  # given up once its path had stayed 6 m for progress_timeout steps, then the same for the next goal
            first = explorer.rejected_at[0]
            assert config.progress_timeout < first <= config.progress_timeout + config.replan_every + 1
            assert len(explorer.rejected_at) >= 2 and explorer.rejected_at[1] - first > config.progress_timeout
