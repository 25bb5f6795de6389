"""Replays: the /nav/ topics round-trip through an MCAP walk log, the replay layout shows them, every step is
logged at its own log time, and the end event says how the episode ended."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from l2m.datasets import replay_log as N
from l2m.datasets import topics as T
from l2m.datasets.walk_log import read_walks
from l2m.pipeline.evaluate import run_unit
from l2m.pipeline.evaluation.protocol import EvalConfig
from l2m.pipeline.evaluation.scoring import EpisodeScore
from l2m.pipeline.evaluation.units import Unit
from l2m.sim.camera import PinholeCamera
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.types import FORWARD, LEFT, EnvConfig, Feedback, Observation, StepInfo
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

CAM = PinholeCamera(width=32, height=24)


def frame(k: int):
    rng = np.random.default_rng(k)
    obs = Observation(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), np.full((24, 32), 3.0, np.float32), (1.0 + k, 2.0, 0.1))
    info = StepInfo(k, (1.0 + k, 2.0, 0.1), np.ones((24, 32), bool), np.zeros((0, 2), np.float32), "")
    return obs, info


def test_nav_messages_round_trip_and_the_walk_still_reads(tmp_path):
    path = tmp_path / "replay.mcap"
    cost = np.ones((20, 30), np.float32)
    cost[5, 5:25] = np.inf
    cost[12:15, 10:12] = 21.0
    known = np.zeros((20, 30), bool)
    known[3:17, 4:27] = True
    with N.ReplayWriter(path, camera=CAM, map_seed=7, config={"agent": "nav"}) as log:
        log.begin_walk(0, (5.0, 2.0, 0.0))
        for k in range(3):
            obs, info = frame(k)
            log.write_nav(
                plan=(np.array([[1.0, 2.0], [3.0, 2.5], [5.0, 2.0]]), (5.0, 2.0)) if k != 1 else None,  # unchanged at k = 1
                costmap=(cost, known, (-1.0, -2.0), 0.25, 41.0),
                affordance=(obs.rgb, np.full((24, 32), 0.5, np.float32)),
                local_window=(4, 8, 8, 14),  # every step, a 4 x 6 cell window
                full_costmap=k == 0,  # the whole map once
            )
            log.write_frame(k, obs, Feedback(0.0, False, 100.0), info, 0 if k < 2 else None)
    walks = list(read_walks(path))
    assert len(walks) == 1 and len(walks[0].frames) == 3
    seen: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=list(N.NAV_TOPICS)):
            assert type(msg).DESCRIPTOR.full_name == schema.name
            seen.setdefault(channel.topic, []).append(msg)
    assert {t: len(v) for t, v in seen.items()} == {N.COSTMAP: 1, N.COSTMAP_LOCAL: 3, N.PATH: 2, N.GOAL: 2, N.AFFORDANCE: 3}
    local = seen[N.COSTMAP_LOCAL][0]
    window = np.frombuffer(local.data, np.uint8).reshape(-1, local.column_count)
    assert window.shape == (4, 6) and (local.pose.position.x, local.pose.position.y) == (-1.0 + 8 * 0.25, -2.0 + 4 * 0.25)
    assert (window[1, :] == N.COST_OBSTACLE).all() and (window[0, :] == 1).all()  # row 5 is the wall
    grid = seen[N.COSTMAP][0]
    data = np.frombuffer(grid.data, np.uint8).reshape(-1, grid.column_count)
    assert data.shape == (14, 23)  # cropped to the observed cells
    assert (grid.pose.position.x, grid.pose.position.y) == (-1.0 + 4 * 0.25, -2.0 + 3 * 0.25)
    assert (data[2, 1:21] == N.COST_OBSTACLE).all() and data[0, 0] == 1
    assert 1 < data[12 - 3, 10 - 4] < 254
    line = seen[N.PATH][0].entities[0].lines[0]
    assert [(p.x, p.y) for p in line.points] == [(1.0, 2.0), (3.0, 2.5), (5.0, 2.0)]
    image = seen[N.AFFORDANCE][0]
    assert (image.width, image.height, image.encoding) == (32, 24, "rgb8")


def test_replay_layout_shows_the_nav_topics_and_nothing_unknown():
    layout = json.loads((Path(N.__file__).parent / "foxglove_replay_layout.json").read_text())
    referenced = set(re.findall(r'"(/[a-z_/]+)', json.dumps(layout["configById"])))
    assert referenced <= {spec.topic for spec in T.TOPICS} | set(N.NAV_TOPICS)
    assert set(N.NAV_TOPICS) <= referenced

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])


def test_the_logged_plan_keeps_its_corners_and_drops_points_in_between():
    path = np.array([[0.0, 0.0], [0.25, 0.0], [0.5, 0.0], [0.5, 0.25], [0.5, 0.5], [0.75, 0.75], [1.0, 1.0], [0.75, 1.0]])
    assert N.path_corners(path).tolist() == [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [1.0, 1.0], [0.75, 1.0]]
    there_and_back = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.0]])
    assert N.path_corners(there_and_back).tolist() == there_and_back.tolist()  # the reversal is a corner
    assert N.path_corners(path[:2]).tolist() == path[:2].tolist()


def _episode(out, task: str, agent: str, **settings):
    """One protocol episode on map 1000 with its replay; its result and the replay's JSON messages, read by mcap's reader,
    as topic -> [(the tick of its log time, the message)]."""
    config = EvalConfig(maps="1000", tasks=(task,), runs=1, **settings)
    unit = Unit(task, 1000, agent=agent, out_dir=str(out), config=config)
    result = run_unit(unit)
    messages: dict[str, list] = {T.ACTION: [], T.FEEDBACK: [], T.EVENTS: [], T.RGB: []}
    with open(unit.replay_path(), "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(messages)):
            body = message.data if channel.topic == T.RGB else json.loads(message.data)
            messages[channel.topic].append(((message.log_time - T.LOG_EPOCH_NS) // T.STEP_NS, body))
    return result, messages


@pytest.fixture(scope="module")
def dying_episode(tmp_path_factory):
    """Exploration on map 1000 that the frontier agent ends by damage (lava) at step 93 of 300."""
    return _episode(tmp_path_factory.mktemp("died"), "exploration", "frontier", exploration_steps=300, exploration_max_damage=40.0)


def test_every_step_logs_one_action_one_feedback_and_its_events_at_its_own_log_time(dying_episode):
    result, messages = dying_episode
    steps = result["steps"]
    assert [(tick, m["step"]) for tick, m in messages[T.FEEDBACK]] == [(k, k) for k in range(steps + 1)]  # steps 0 (reset) .. the last
    assert [(tick, m["step"]) for tick, m in messages[T.ACTION]] == [(k, k) for k in range(steps)]  # none after the last frame
    assert [tick for tick, _ in messages[T.RGB]] == [*range(0, steps, EvalConfig().replay_every), steps]  # the camera stays at --replay-every
    damaged = [m["step"] for _, m in messages[T.FEEDBACK] if m["damage"] > 0]
    bumped = [m["step"] for _, m in messages[T.FEEDBACK] if m["bump"]]
    events = [(tick, m["step"], m["kind"]) for tick, m in messages[T.EVENTS]]
    assert len(damaged) >= 2 and [s for t, s, k in events if k == "damage"] == damaged  # each damage at its step, not its block's frame
    assert [s for _, s, k in events if k == "bump"] == bumped
    assert all(tick == step for tick, step, _ in events)
    assert sum(m["damage"] for _, m in messages[T.EVENTS]) == result["damage"]


def test_an_episode_ended_by_damage_ends_died(dying_episode):
    result, messages = dying_episode
    assert result["steps"] < 300 and result["damage"] >= 40.0
    *_, (tick, end) = messages[T.EVENTS]
    assert (end["kind"], end["step"], tick) == ("died", result["steps"], result["steps"])


def test_an_episode_whose_budget_runs_out_ends_timeout(tmp_path):
    result, messages = _episode(tmp_path, "navigation", "nav", navigation_steps=25)
    assert not result["reached"] and result["travelled"] > 1.0
    *_, (tick, end) = messages[T.EVENTS]
    assert (end["kind"], end["step"], tick) == ("timeout", 25, 25)


def test_stuck_is_no_progress_over_the_agents_window_and_a_person_stopping_is_stopped():
    """Ground truth decides: turning in place for the whole no-progress window is stuck, unless the agent holds at
    where it believed its goal was (drift); walking out of it is a timeout; an episode that ends early was stopped."""
    config = EvalConfig()
    window = config.agent.progress_timeout
    world = generate_map(1000)
    env = Env(world, EnvConfig(monsters=False))

    def score_after(actions):
        _, info = env.reset(seed=0)
        score = EpisodeScore(config, "navigation", world, env.camera, info)
        for k, action in enumerate(actions, 1):
            prev = info.true_pose
            _, feedback, info = env.step(action)
            assert not score.moved(prev, feedback, info, k)
        return score

    turning = score_after([FORWARD] * 4 + [LEFT] * window)
    assert turning.end_kind(ran_out=True) == "stuck"
    assert turning.end_kind(ran_out=True, believed_arrived=True) == "timeout"
    assert turning.end_kind(ran_out=False) == "stopped"
    assert score_after([LEFT] * 10).end_kind(ran_out=True) == "stuck"  # shorter than the window: the whole episode
    assert score_after([LEFT] * (window - 4) + [FORWARD] * 4).end_kind(ran_out=True) == "timeout"  # 1 m ahead at the end
