"""play: a person drives the agent (the paper's human baseline, §4.1), scored by evaluate's scorer.

    result = play(PlayConfig(map=1000, task="exploration"), "runs/human", live="127.0.0.1:8765")

The person sees what an agent sees: the camera, the depth, and a map built from
those observations at the *estimated* pose (the :class:`HumanAgent`'s, the same
mapper as every agent's), streamed live to Foxglove without any ground truth
(see :mod:`l2m.pipeline.live`). Commands come from Foxglove (Teleop panel or a
Publish panel), from the terminal keyboard, or from an action file (one of
``forward``, ``left``, ``right`` a line; the scripted human), all through one
:class:`~l2m.pipeline.live.CommandQueue`. One command is one step of the
protocol's budget; with ``turn_and_move`` a command may also be
``forward+left`` / ``forward+right``, run as a turn then a forward step of the
sim, which the paper's humans could do at once: such a run is the agent
``human+turn-and-move``, its own row in the report.

Output, as evaluate's units: ``episodes/<task>/<agent>/mNNNN-rNN.json`` (the
result, scored by :class:`~l2m.pipeline.evaluation.scoring.EpisodeScore`), ``.actions``
beside it (the commands, replayable with ``actions_file``), and the MCAP replay
under ``replays/``.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from l2m.datasets.files import atomic_path, write_json_atomic
from l2m.errors import ConfigError, L2MError, invalid
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import FORWARD, LEFT, RIGHT, Observation

from .evaluation.episode import Episode
from .evaluation.human import PROTOCOL_KEYS
from .evaluation.protocol import EvalConfig, episode_seed
from .evaluation.units import RESULT_VERSION, Unit
from .live import COMMANDS, END, TURN_AND_MOVE, CommandQueue, LiveServer
from .nav.agents import MappingAgent
from .signals import Interrupted, on_stop_signals
from .stage import execution, recipe_of

REPUBLISH_S = 0.25  # while waiting for a command, the current frame and maps go out again this often [s]
_ENV_ACTIONS = {"forward": (FORWARD,), "left": (LEFT,), "right": (RIGHT,), "forward+left": (LEFT, FORWARD), "forward+right": (RIGHT, FORWARD)}


class PlayError(L2MError):
    """A bad play input (one line, naming the problem)."""


@dataclass(frozen=True)
class PlayConfig:
    """One human episode: the map, the task, the controls; the rest of the protocol is evaluate's defaults."""

    map: int = 1000  # the map seed to play (the test maps are 1000 on)
    task: str = "exploration"  # exploration or navigation
    run: int = 0  # episode index: the same seed as the agents' run of this index
    turn_and_move: bool = False  # also accept forward+left / forward+right (scored as the agent human+turn-and-move)
    steps: int = 0  # command budget (0 = evaluate's exploration_steps or navigation_steps)
    resolution: str = "96x72"  # camera image size (the evaluation's, to be comparable)
    monsters: bool = True  # dynamic hazards on
    seed: int = 0  # base of the episode's seed (the evaluation's, to be comparable)
    overwrite: bool = execution(False)

    def __post_init__(self) -> None:
        problems = []
        if self.task not in ("exploration", "navigation"):
            problems.append(f"task must be exploration or navigation, got {self.task!r}")
        if self.map < 0 or self.run < 0 or self.steps < 0:
            problems.append("map, run and steps must be >= 0")
        try:
            PinholeCamera.from_resolution(self.resolution)
        except ConfigError as exc:
            problems.append(str(exc))
        invalid("PlayConfig", problems)

    @property
    def protocol(self) -> EvalConfig:
        """The evaluation protocol this episode is played under (a human run is logged whole: replay_every 1)."""
        budget = {} if not self.steps else {"navigation_steps" if self.task == "navigation" else "exploration_steps": self.steps}
        return EvalConfig(maps=str(self.map), tasks=(self.task,), resolution=self.resolution, monsters=self.monsters, seed=self.seed, replay_every=1, **budget)

    @property
    def agent(self) -> str:
        return "human+turn-and-move" if self.turn_and_move else "human"

    @property
    def budget(self) -> int:
        """Commands the person may give [steps]."""
        protocol = self.protocol
        return protocol.navigation_steps if self.task == "navigation" else protocol.exploration_steps


class HumanAgent(MappingAgent):
    """A person at the controls. Maps what it senses at its estimated pose like every agent; the person decides.

    Navigation: ``goal`` is shown in the odometry frame, as a navigation agent holds it.
    """

    name = "human"

    def reset(self, camera, start_odometry, goal=None) -> None:
        super().reset(camera, start_odometry, goal)
        if goal is not None:
            x0, y0, th = start_odometry
            fwd, left = goal
            self.goal = (x0 + fwd * np.cos(th) - left * np.sin(th), y0 + fwd * np.sin(th) + left * np.cos(th))

    def see(self, obs: Observation) -> None:
        """Put this frame into the map at the pose estimate (before the person decides, so the live map shows it)."""
        self._localise(obs)
        self._observe(obs)

    def _decide(self, obs, feedback) -> int:
        raise RuntimeError("a person decides through the command queue, not act()")


def read_actions(path: str | Path, turn_and_move: bool) -> list[str]:
    """An action file: one command a line (blank lines and ``#`` comments skipped); PlayError naming the bad line."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise PlayError(f"{path}: cannot read the action file ({exc})") from None
    allowed = COMMANDS if turn_and_move else tuple(c for c in COMMANDS if c not in TURN_AND_MOVE)
    commands = []
    for number, line in enumerate(lines, 1):
        command = line.split("#", 1)[0].strip()
        if not command:
            continue
        if command not in allowed:
            hint = " (turn-and-move needs --turn-and-move)" if command in TURN_AND_MOVE else ""
            raise PlayError(f"{path}:{number}: {command!r} is not one of {', '.join(allowed)}{hint}")
        commands.append(command)
    return commands


@contextlib.contextmanager
def keyboard(commands: CommandQueue, turn_and_move: bool):
    """The terminal fallback: w / up = forward, a / left = left, d / right = right, q / e = forward+left / +right
    (with turn-and-move), x (or Ctrl-C) = end the episode. Only when stdin is a terminal; the terminal is restored on exit."""
    if not sys.stdin.isatty():
        yield False
        return
    import select
    import termios
    import tty

    keys = {"w": "forward", "\x1b[A": "forward", "a": "left", "\x1b[D": "left", "d": "right", "\x1b[C": "right"}
    if turn_and_move:
        keys |= {"q": "forward+left", "e": "forward+right"}
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            if not select.select([fd], [], [], 0.1)[0]:
                continue
            typed = os.read(fd, 64).decode(errors="replace")
            while typed:  # keys typed quickly arrive together; an arrow is a 3-character escape sequence
                n = 3 if typed.startswith("\x1b[") else 1
                key, typed = typed[:n], typed[n:]
                if key == "x":
                    commands.quit()
                elif key in keys:
                    commands.offer(keys[key])

    tty.setcbreak(fd, termios.TCSANOW)  # TCSANOW keeps keys typed while the episode was starting (TCSAFLUSH would drop them)
    thread = threading.Thread(target=run, name="keyboard", daemon=True)
    thread.start()
    try:
        yield True
    finally:
        stop.set()
        thread.join(timeout=1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def play(
    config: PlayConfig,
    out_dir: str | Path,
    *,
    live: str | LiveServer | None = None,
    live_token: str | None = None,
    actions_file: str | Path | None = None,
    commands: CommandQueue | None = None,
    say=print,
) -> dict[str, Any]:
    """Play one episode; write its result, its commands and its replay under ``out_dir``; return the result.

    live: [HOST:]PORT of the Foxglove WebSocket server to start, or a running one (made with ``commands``)
    live_token: the token its clients show (None: a new one, printed with the URL)
    commands: the queue a running ``live`` server feeds (default: a new one)
    actions_file: drive from this file instead of a person (the episode ends when it runs out)
    """
    unit = Unit(config.task, config.map, agent=config.agent, run=config.run, out_dir=str(out_dir), config=config.protocol)
    result_path = unit.result_path()
    if result_path.exists() and not config.overwrite:  # a person's run is not recomputed from its recipe
        raise PlayError(f"{result_path} exists: play another --run, into another --out, or --overwrite it")
    scripted = None if actions_file is None else read_actions(actions_file, config.turn_and_move)
    commands = commands or CommandQueue(config.turn_and_move)
    with contextlib.ExitStack() as stack:
        stack.enter_context(on_stop_signals(commands.stop))  # Ctrl-C and SIGTERM end the episode, which is saved
        server = live
        if isinstance(live, str):
            server = stack.enter_context(LiveServer(live, commands=commands, ground_truth=False, token=live_token))
        if scripted is not None:
            commands.feed(scripted)
        elif not stack.enter_context(keyboard(commands, config.turn_and_move)) and server is None:
            raise PlayError("nothing to play with: give --live HOST:PORT, --actions FILE, or run in a terminal")
        if server is not None:
            say(f"live: Foxglove -> Open connection -> {server.url} (commands: Teleop panel on /cmd_vel, or /teleop/action)")
        result, played = _episode(config, unit, commands, server)
    with atomic_path(result_path.with_suffix(".actions")) as tmp:
        tmp.write_text("".join(f"{c}\n" for c in played))
    write_json_atomic(result_path, result)
    if commands.stopped_by:
        raise Interrupted(commands.stopped_by)
    return result


def _episode(config: PlayConfig, unit: Unit, commands: CommandQueue, server: LiveServer | None) -> tuple[dict[str, Any], list[str]]:
    protocol = config.protocol
    agent = HumanAgent(protocol.agent, None, episode_seed(protocol, config.map, config.run))
    agent.name = config.agent
    played: list[str] = []
    pending: list[int] = []  # env actions of the command being carried out
    ended = "budget"
    with contextlib.ExitStack() as stack:
        episode = Episode(unit, stack, server, agent=agent, human={"turn_and_move": config.turn_and_move})
        score, recorder = episode.score, episode.recorder
        begun = False
        while pending or len(played) < config.budget:
            score.observe(episode.obs, episode.info, sample=not pending and len(played) % protocol.coverage_every == 0)
            agent.see(episode.obs)
            recorder.begin(episode.steps, episode.obs, episode.feedback, episode.info, agent)
            begun = True
            if not pending:
                command = _wait(commands, server)
                if command == END:
                    ended = "interrupted" if commands.stopped_by else "actions_end" if commands.fed else "quit"
                    break
                played.append(command)
                pending = list(_ENV_ACTIONS[command])
            action = pending.pop(0)
            recorder.end(action)
            begun = False
            if episode.step(action, count=len(played)):
                ended = "reached" if score.reached_at is not None else "damage"
                pending = []
                break
        ran_out = ended == "budget"
        if begun:  # the person quit while looking at this frame (already scored and mapped): it is the last one
            recorder.end(None, episode.end_kind(ran_out))
        else:
            episode.close(ran_out)
    result = score.result(
        agent=config.agent, map_seed=config.map, run=config.run, seed=episode.seed, steps=len(played), agent_map_area=agent.map.explored_area()
    )  # fmt: skip
    result |= {
        "human": {
            "turn_and_move": config.turn_and_move,
            "commands": len(played),
            "env_steps": episode.steps,
            "ended": ended,
            "source": "actions file" if commands.fed else ("live" if server is not None else "keyboard"),
            "rejected": dict(commands.rejected),
        },
        "protocol": {k: protocol.to_json()[k] for k in PROTOCOL_KEYS[config.task]},
        "recipe": {"stage": "play", "result_version": RESULT_VERSION, "config": recipe_of(config)},
    }
    return result, played


def _wait(commands: CommandQueue, server: LiveServer | None) -> str:
    """The next command; while none comes, the current frame and maps go out again every REPUBLISH_S."""
    while True:
        command = commands.take(REPUBLISH_S)
        if command is not None:
            return command
        if server is not None:
            server.republish()
