"""The live view and teleop: a Foxglove protocol client watches and drives a short human episode."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from foxglove_client import FoxgloveClient
from l2m.datasets import replay_log
from l2m.datasets import topics as T
from l2m.datasets.walk_log import read_walks
from l2m.pipeline.evaluate import EvalConfig, EvaluateError, evaluate
from l2m.pipeline.live import CommandQueue, LiveError, LiveServer, parse_address, parse_command
from l2m.pipeline.live_guard import origin_allowed
from l2m.pipeline.play import PlayConfig, PlayError, play, read_actions
from l2m.sim.types import ACTIONS
from mcap.reader import make_reader

MAP = 1000
ROOT = Path(__file__).resolve().parents[1]
STEPS = 6  # the command budget of the test episodes


def twist(v: float = 0.0, w: float = 0.0) -> bytes:
    return json.dumps({"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": w}}).encode()


@pytest.mark.parametrize(
    "topic, data, turn_and_move, expected",
    [
        ("/cmd_vel", twist(0.5), False, ("forward", "")),
        ("/cmd_vel", twist(0.0, 1.0), False, ("left", "")),
        ("/cmd_vel", twist(0.0, -0.3), False, ("right", "")),
        ("/cmd_vel", twist(0.5, 1.0), True, ("forward+left", "")),
        ("/cmd_vel", twist(0.5, 1.0), False, (None, "turn_and_move_off")),
        ("/cmd_vel", twist(-0.5), False, (None, "out_of_range")),
        ("/cmd_vel", twist(0.0, 0.0), False, (None, "out_of_range")),
        ("/cmd_vel", b'{"linear": {"x": 1e9}}', False, (None, "out_of_range")),
        ("/cmd_vel", b'{"linear": {"x": NaN}}', False, (None, "out_of_range")),
        ("/cmd_vel", b'{"linear": {"x": "fast"}}', False, (None, "malformed")),
        ("/cmd_vel", b'{"linear": [1]}', False, (None, "malformed")),
        ("/cmd_vel", b"\xff\xfe", False, (None, "malformed")),
        ("/teleop/action", b'{"action": "right"}', False, ("right", "")),
        ("/teleop/action", b'{"action": "jump"}', False, (None, "out_of_range")),
        ("/teleop/action", b'["forward"]', False, (None, "malformed")),
        ("/teleop/action", b'{"action": "forward"}' + b" " * 5000, False, (None, "malformed")),
        ("/camera/rgb", b'{"action": "forward"}', False, (None, "unknown_topic")),
    ],
)
def test_client_messages_are_validated(topic, data, turn_and_move, expected):
    assert parse_command(topic, "json", data, turn_and_move) == expected


def test_protobuf_commands_are_rejected_and_addresses_parsed():
    assert parse_command("/cmd_vel", "protobuf", twist(0.5), False) == (None, "bad_encoding")
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(LiveError, match="PORT or HOST:PORT"):
        parse_address("localhost:http")


def test_missing_sdk_is_one_line_naming_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(LiveError, match=r"pip install '\.\[live\]'"):
        LiveServer("127.0.0.1:0")


def test_a_client_watches_and_drives_a_human_episode(tmp_path):
    commands = CommandQueue(turn_and_move=False)
    config = PlayConfig(map=MAP, task="exploration", steps=STEPS)
    result: dict = {}
    with LiveServer("127.0.0.1:0", commands=commands, ground_truth=False) as server:
        # a daemon: should the test fail while the episode waits for a command, pytest still exits
        episode = threading.Thread(target=lambda: result.update(play(config, tmp_path, live=server, commands=commands, say=lambda s: None)), daemon=True)
        episode.start()
        client = FoxgloveClient(server.port, token=server.token)
        try:
            client.wait_for(lambda: "clientPublish" in client.server_info.get("capabilities", []))
            # channels are advertised one by one: subscribe once every topic checked below is known
            watched = {T.RGB, T.DEPTH, T.TF, T.ACTION, replay_log.COSTMAP, replay_log.PATH}
            client.wait_for(lambda: watched <= {ch["topic"] for ch in client.channels.values()})
            client.subscribe_all()
            # the episode waits for a command and republishes frame 0 and the maps: a late client sees them
            client.wait_for(lambda: {T.RGB, T.DEPTH, replay_log.COSTMAP, replay_log.PATH} <= {t for t, _, _ in client.received})
            client.wait_for(lambda: sum(t == T.RGB for t, _, _ in client.received) >= 3)  # republished while it waits
            assert {lt for t, lt, _ in client.received if t == T.RGB} == {T.LOG_EPOCH_NS}  # frame 0, nothing moved
            client.advertise(1, "/cmd_vel", schema_name="geometry_msgs/Twist")
            client.advertise(2, "/teleop/action")
            client.advertise(3, "/somewhere/else")
            client.advertise(4, "/cmd_vel", encoding="protobuf")
            client.pump(0.2)
            for bad_channel, payload in ((1, b"{not json"), (1, twist(-1.0)), (1, twist(0.5, 1.0)), (2, b'{"action": 3}'), (3, b'{"action": "left"}'), (4, twist(0.5))):
                client.publish(bad_channel, payload)
            for channel, payload in ((1, twist(0.5)), (1, twist(0.5)), (2, b'{"action": "left"}'), (1, twist(0.0, -1.0)), (1, twist(0.5)), (2, b'{"action": "forward"}')):
                client.publish(channel, payload)
                client.pump(0.05)
            episode.join(timeout=60)
            assert not episode.is_alive()
            client.pump(0.3)
        finally:
            commands.quit()  # ends an episode still waiting (a failed test); a no-op after the budget is spent
            client.close()
    played = ["forward", "forward", "left", "right", "forward", "forward"]
    human = result["human"]
    assert human["commands"] == 6 and human["ended"] == "budget" and human["source"] == "live"
    assert human["rejected"] == {"malformed": 2, "out_of_range": 1, "turn_and_move_off": 1, "unknown_topic": 1, "bad_encoding": 1}
    episode_dir = tmp_path / "episodes" / "exploration" / "human"
    assert (episode_dir / "m1000-r00.actions").read_text().split() == played
    # the agent did what the client said: the replay's actions, and it moved forward
    walk = next(read_walks(tmp_path / "replays" / "exploration" / "human" / "m1000-r00.mcap", ground_truth=True))
    assert [ACTIONS[f.action] for f in walk.frames[:-1]] == played
    assert result["travelled"] > 0.5 and result["steps"] == 6
    # everything streamed decodes with its advertised schema; no ground truth reaches the person
    topics = {t for t, _, _ in client.received}
    assert not any(t.startswith("/gt/") for t in topics) and not any(ch["topic"].startswith("/gt/") for ch in client.channels.values())
    for topic, _, payload in client.received:
        msg = client.decode(topic, payload)
        if topic == T.RGB:
            assert (msg.width, msg.height, msg.encoding, len(msg.data)) == (96, 72, "rgb8", 96 * 72 * 3)
        elif topic == T.TF:
            assert {tr.child_frame_id for tr in msg.transforms} == {T.AGENT_FRAME, T.CAMERA_FRAME}
        elif topic == replay_log.COSTMAP:
            assert msg.column_count > 0 and len(msg.data) % msg.column_count == 0
        elif topic == T.ACTION:
            assert msg["name"] in ACTIONS
    live_actions = [client.decode(t, p)["name"] for t, _, p in client.received if t == T.ACTION]
    assert live_actions == played
    # the same commands from the saved .actions file give the same replay, byte for byte
    play(config, tmp_path / "again", actions_file=episode_dir / "m1000-r00.actions", say=lambda s: None)
    replay = ("replays", "exploration", "human", "m1000-r00.mcap")
    assert tmp_path.joinpath(*replay).read_bytes() == (tmp_path / "again").joinpath(*replay).read_bytes()


def _script(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_scripted_human_gives_the_same_replay_bytes_twice(tmp_path):
    actions = _script(tmp_path / "run.actions", ["forward", "# a comment", "left", "", "forward+right", "forward", "right"])
    config = PlayConfig(map=MAP, task="navigation", turn_and_move=True, steps=STEPS)
    first = play(config, tmp_path / "a", actions_file=actions, say=lambda s: None)
    second = play(config, tmp_path / "b", actions_file=actions, say=lambda s: None)
    replay = ("replays", "navigation", "human+turn-and-move", "m1000-r00.mcap")
    assert (tmp_path / "a").joinpath(*replay).read_bytes() == (tmp_path / "b").joinpath(*replay).read_bytes()
    assert first == second
    assert first["agent"] == "human+turn-and-move" and first["human"]["turn_and_move"] is True
    # forward+right is a turn then a forward step of the sim, one command of the budget
    assert first["human"]["commands"] == 5 and first["human"]["env_steps"] == 6 and first["human"]["ended"] == "actions_end"
    walk = next(read_walks(tmp_path.joinpath("a", *replay)))
    assert [ACTIONS[f.action] for f in walk.frames[:-1]] == ["forward", "left", "right", "forward", "forward", "right"]
    assert walk.events[-1].kind == "stopped"  # the actions file ran out before the budget
    with open(tmp_path.joinpath("a", *replay), "rb") as f:
        assert {c.topic for c in make_reader(f).get_summary().channels.values()} >= {T.RGB, replay_log.COSTMAP, T.SCENE}
    # the .actions file replays the run
    again = play(config, tmp_path / "c", actions_file=tmp_path / "a" / "episodes" / "navigation" / "human+turn-and-move" / "m1000-r00.actions", say=lambda s: None)
    assert np.isclose(again["travelled"], first["travelled"])


def test_bad_action_files_and_existing_results_are_one_line_errors(tmp_path):
    with pytest.raises(PlayError, match=r"bad\.txt:2: 'back'"):
        read_actions(_script(tmp_path / "bad.txt", ["forward", "back"]), False)
    with pytest.raises(PlayError, match="needs --turn-and-move"):
        read_actions(_script(tmp_path / "combo.txt", ["forward+left"]), False)
    config = PlayConfig(map=MAP, steps=STEPS)
    play(config, tmp_path / "out", actions_file=_script(tmp_path / "ok.txt", ["forward"]), say=lambda s: None)
    with pytest.raises(PlayError, match="exists"):
        play(config, tmp_path / "out", actions_file=tmp_path / "ok.txt", say=lambda s: None)
    again = play(replace(config, overwrite=True), tmp_path / "out", actions_file=_script(tmp_path / "two.txt", ["left", "left"]), say=lambda s: None)
    assert again["human"]["commands"] == 2


def test_evaluate_reports_the_human_row_beside_the_agents(tmp_path):
    config = PlayConfig(map=MAP, task="exploration", steps=STEPS)
    human = play(config, tmp_path / "human", actions_file=_script(tmp_path / "a.txt", ["forward"] * 4 + ["left"] * 2), say=lambda s: None)
    eval_config = EvalConfig(maps=str(MAP), tasks=("exploration",), runs=1, exploration_agents=("random", "frontier"), exploration_steps=STEPS)
    report = evaluate(eval_config, None, tmp_path / "eval", quiet=True, human=tmp_path / "human")
    rows = report["exploration"]["all"]
    assert list(rows) == ["random", "frontier", "human"]
    assert rows["human"]["area_mean"] == human["explored_area"] and rows["human"]["runs"] == 1
    assert "| all | human | 1 |" in (tmp_path / "eval" / "report.md").read_text()
    play(replace(config, task="navigation"), tmp_path / "human", actions_file=tmp_path / "a.txt", say=lambda s: None)
    nav_config = EvalConfig(maps=str(MAP), tasks=("navigation",), navigation_agents=("nav",), navigation_steps=STEPS)
    nav = evaluate(nav_config, None, tmp_path / "eval-nav", quiet=True, human=tmp_path / "human")["navigation"]["all"]
    assert list(nav) == ["nav", "human"] and nav["human"]["trials"] == 1
    other = EvalConfig(maps=str(MAP), tasks=("exploration",), runs=1, exploration_agents=("random",), exploration_steps=7)
    with pytest.raises(EvaluateError, match="another protocol.*exploration_steps 6 != 7"):
        evaluate(other, None, tmp_path / "eval2", quiet=True, human=tmp_path / "human")
    with pytest.raises(EvaluateError, match="workers 1"):
        evaluate(replace(eval_config, workers=2), None, tmp_path / "eval3", quiet=True, live="127.0.0.1:0")


def test_the_play_layout_drives_the_teleop_topic_and_shows_no_ground_truth():
    from pathlib import Path

    from l2m.pipeline.live import CMD_VEL

    text = (Path(replay_log.__file__).parent / "foxglove_play_layout.json").read_text()
    layout = json.loads(text)
    assert layout["configById"]["Teleop!drive"]["topic"] == CMD_VEL
    assert "/gt/" not in text and T.AGENT_TRUE_FRAME not in text


def test_evaluate_streams_an_agent_episode_with_ground_truth(tmp_path):
    from l2m.pipeline.evaluate import run_unit
    from l2m.pipeline.evaluation.units import Unit
    from l2m.sim.env import Env
    from l2m.sim.mapgen import generate_map

    config = EvalConfig(maps=str(MAP), tasks=("exploration",), runs=1, exploration_agents=("frontier",), exploration_steps=8, costmap_every=4)
    with LiveServer("127.0.0.1:0") as server:
        env = Env(generate_map(MAP), config.env)
        with replay_log.ReplayWriter(tmp_path / "warm.mcap", camera=env.camera, map_seed=MAP, config={}, mirror=server):
            pass  # the channels exist before the episode, so the client can subscribe first
        client = FoxgloveClient(server.port)
        try:
            client.wait_for(lambda: len(client.channels) >= 16)
            assert "clientPublish" not in client.server_info["capabilities"]  # watching only: evaluate takes no commands
            client.subscribe_all()
            client.pump(0.3)
            result = run_unit(Unit("exploration", MAP, agent="frontier", out_dir=str(tmp_path), config=config), live=server)
            client.wait_for(lambda: sum(t == T.TF for t, _, _ in client.received) >= result["steps"] + 1)  # a tick a step
            client.pump(0.2)
        finally:
            client.close()
    topics = {t for t, _, _ in client.received}
    assert {T.SCENE, T.MONSTERS, T.NAVIGABILITY, replay_log.COSTMAP, replay_log.PATH, replay_log.GOAL} <= topics
    tf = [client.decode(t, p) for t, _, p in client.received if t == T.TF][-1]
    assert T.AGENT_TRUE_FRAME in {tr.child_frame_id for tr in tf.transforms}
    # what streamed is what the replay holds, message for message
    with open(tmp_path / "replays" / "exploration" / "frontier" / "m1000-r00.mcap", "rb") as f:
        logged = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert [m for m in client.received] == logged


def test_the_terminal_keyboard_drives_the_agent(tmp_path):
    import os
    import pty
    import subprocess
    import time
    from pathlib import Path

    leader, follower = pty.openpty()
    cli = Path(__file__).resolve().parents[1] / "cli.py"
    proc = subprocess.Popen(
        [sys.executable, str(cli), "play", "--map", str(MAP), "--steps", "4", "--out", str(tmp_path)],
        stdin=follower, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    os.close(follower)
    try:
        time.sleep(3.0)  # imports and the first frame; keys typed before the terminal is in cbreak mode still queue
        for keys in (b"w", b"a\x1b[C", b"w"):  # forward; left and right (an arrow) typed together; forward
            os.write(leader, keys)
            time.sleep(0.3)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(leader)
    assert proc.returncode == 0, out.decode()
    played = (tmp_path / "episodes" / "exploration" / "human" / "m1000-r00.actions").read_text().split()
    assert played == ["forward", "left", "right", "forward"]
    assert json.loads((tmp_path / "episodes" / "exploration" / "human" / "m1000-r00.json").read_text())["human"]["source"] == "keyboard"


@pytest.mark.parametrize(
    ("origin", "admitted"),
    [(None, True), ("http://localhost:3000", True), ("http://127.0.0.1", True), ("https://[::1]:8080", True), ("file://", True),
     ("https://app.foxglove.dev", True), ("https://evil.example", False), ("http://localhost.evil.example", False), ("null", False),
     ("https://app.foxglove.dev.evil.example", False)],
)
def test_the_guard_admits_local_origins_and_the_foxglove_app_only(origin, admitted):
    assert origin_allowed(origin) is admitted


def test_a_foreign_origin_and_a_missing_token_are_refused_at_the_handshake():
    from websockets.exceptions import InvalidStatus

    with LiveServer("127.0.0.1:0") as viewer:  # evaluate's stream takes no commands: no token, but the Origin check
        assert viewer.token is None and viewer.url == f"ws://localhost:{viewer.port}"
        with pytest.raises(InvalidStatus, match="403"):
            FoxgloveClient(viewer.port, origin="https://evil.example")
        client = FoxgloveClient(viewer.port, origin="https://app.foxglove.dev")
        client.wait_for(lambda: client.server_info.get("op") == "serverInfo")
        client.close()
    with LiveServer("127.0.0.1:0", commands=CommandQueue()) as teleop:  # play: every client may publish, so needs the token
        assert teleop.token and teleop.url == f"ws://localhost:{teleop.port}/?token={teleop.token}"
        for token in (None, "wrong"):
            with pytest.raises(InvalidStatus, match="403"):
                FoxgloveClient(teleop.port, token=token)
        with pytest.raises(InvalidStatus, match="403"):
            FoxgloveClient(teleop.port, token=teleop.token, origin="https://evil.example")
        client = FoxgloveClient(teleop.port, token=teleop.token)
        client.wait_for(lambda: "clientPublish" in client.server_info.get("capabilities", []))
        client.close()
    with LiveServer("127.0.0.1:0", commands=CommandQueue(), token="chosen") as chosen:
        assert chosen.url.endswith("/?token=chosen")


def test_sigterm_ends_a_live_play_which_is_saved_and_exits_non_zero(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "cli.py"), "play", "--map", str(MAP), "--steps", "5", "--live", "127.0.0.1:0", "--out", str(tmp_path)],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline()  # "live: Foxglove -> Open connection -> ws://localhost:PORT/?token=..."
        assert "/?token=" in line, line
        time.sleep(0.5)  # the episode waits for a command
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1].startswith("interrupted (SIGTERM): what was complete is saved")
    result = json.loads((tmp_path / "episodes" / "exploration" / "human" / f"m{MAP}-r00.json").read_text())
    assert result["human"]["ended"] == "interrupted" and result["human"]["commands"] == 0
    replays = list(tmp_path.rglob("*.mcap"))
    assert len(replays) == 1 and replays[0].stat().st_size > 0 and not list(tmp_path.rglob("*.tmp"))
