"""The one episode loop, for the agents, the RL policies and a person at the controls, and its replay.

An :class:`Episode` is one (task, agent, map, run): the world, the env, the
agent, the :class:`~.scoring.EpisodeScore` and the :class:`EpisodeRecorder`
feeding its MCAP replay; its :meth:`~Episode.step` takes an action and scores
and records its outcome. :func:`run_episodes` runs K episodes in lockstep: at
each tick every agent perceives (localises, builds its model input), the frames
of every episode whose agent uses a model go through that model in one forward
pass, and every agent decides. Episodes share nothing else, so each runs as it
would alone; only the batched prediction may differ from batch 1 in the last
bits, and the same K over the same units gives the same bytes.
:func:`l2m.pipeline.play.play` drives an :class:`Episode` with a person's commands.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
from l2m.datasets.files import atomic_path
from l2m.datasets.replay_log import ReplayWriter
from l2m.datasets.walk_log import WalkEvent, step_events
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map
from l2m.sim.types import Feedback

from ..nav.agents import RL_AGENT_NAMES, MappingAgent, make_agent
from .predictor import model_affordance, predict_frames
from .protocol import EvalConfig, base_agent, episode_seed, relative_goal, uses_model
from .scoring import EpisodeScore
from .units import Unit


def build_agent(unit: Unit, seed: int) -> MappingAgent:
    """The agent of an episode unit: a planner of ``AGENT_NAMES`` (the affordance ones with the unit's model),
    or a train-rl policy (``ppo``, ``ppo-nav``: the rl extra, imported only here)."""
    config = unit.config
    name = base_agent(unit.agent)
    if name in RL_AGENT_NAMES:
        return build_rl_agent(name, unit.rl_model, config.agent, seed)
    affordance = model_affordance(unit.model_path, config.threads, config.device) if uses_model(unit.agent) else None
    return make_agent(name, affordance=affordance, seed=seed, config=config.agent)


def build_rl_agent(name: str, policy: str | None, config, seed: int = 0) -> MappingAgent:
    """``ppo`` or ``ppo-nav`` driven by the train-rl model at ``policy``."""
    if policy is None:
        raise ValueError(f"agent {name!r} needs a PPO model (--rl-model)")
    from ..rl.agent import PPOAgent

    return PPOAgent(name, policy, config, seed)


def open_replay(stack: contextlib.ExitStack, unit: Unit, env: Env, world, seed: int, live=None, **extra) -> ReplayWriter:
    """The unit's replay writer, written under a temporary name and renamed when ``stack`` closes cleanly."""
    tmp = stack.enter_context(atomic_path(unit.replay_path()))
    meta = {"task": unit.task, "agent": unit.agent, "run": unit.run, "seed": seed, "eval": unit.config.to_json()} | extra
    if live is not None:
        live.new_episode()
    return stack.enter_context(ReplayWriter(tmp, camera=env.camera, map_seed=unit.map_seed, config=meta, world=world, mirror=live))


class Episode:
    """One episode's world, env, agent, scorer and replay (``stack`` closes the replay: renamed when complete).

    ``agent``: a person's :class:`~l2m.pipeline.play.HumanAgent` (default: :func:`build_agent`);
    ``live`` streams the replay; ``replay`` False writes none; ``replay_meta`` joins the replay's metadata.
    """

    def __init__(
        self, unit: Unit, stack: contextlib.ExitStack, live=None, agent: MappingAgent | None = None, replay: bool = True, **replay_meta: Any
    ) -> None:
        config = unit.config
        self.unit, self.config = unit, config
        self.world = generate_map(unit.map_seed)
        self.env = Env(self.world, config.env)
        self.seed = episode_seed(config, unit.map_seed, unit.run)
        self.navigation = unit.task == "navigation"
        self.agent = build_agent(unit, self.seed) if agent is None else agent
        self.obs, self.info = self.env.reset(seed=self.seed)
        goal = relative_goal(self.world.start, self.world.nav_goal) if self.navigation else None
        self.agent.reset(self.env.camera, self.obs.odometry, goal)
        self.score = EpisodeScore(config, unit.task, self.world, self.env.camera, self.info)
        self.budget = config.navigation_steps if self.navigation else config.exploration_steps  # [steps]
        self.feedback = Feedback(0.0, False, config.env.health)
        self.steps = 0  # env steps taken
        self.recorder: EpisodeRecorder | None = None
        if config.replays and replay:
            writer = open_replay(stack, unit, self.env, self.world, self.seed, live, **replay_meta)
            self.recorder = EpisodeRecorder(writer, config, (*self.world.nav_goal, 0.0) if self.navigation else None, unit.run)

    def step(self, action: int, count: int | None = None) -> bool:
        """Take ``action``; score and record its outcome (``count``: the steps the scorer counts, default the env's).
        True when the episode ends with it."""
        prev = self.info.true_pose
        self.obs, self.feedback, self.info = self.env.step(action)
        self.steps += 1
        return self.score.moved(prev, self.feedback, self.info, self.steps if count is None else count)

    def end_kind(self, ran_out: bool) -> str:
        """How the episode ended (:meth:`~.scoring.EpisodeScore.end_kind`; ``ran_out``: its budget is spent)."""
        agent = self.agent
        holding = self.navigation and agent.goal is not None and self.score.believed_arrived(agent.pose, agent.goal)
        return self.score.end_kind(ran_out, believed_arrived=holding)

    def close(self, ran_out: bool) -> None:
        """Score the last observation and write the replay's last frame (with the end event; ``ran_out``: the budget is spent)."""
        self.score.observe(self.obs, self.info, sample=False)
        if self.recorder is not None:
            self.recorder.finish(self.steps, self.obs, self.feedback, self.info, self.agent, self.end_kind(ran_out))

    def result(self) -> dict[str, Any]:
        """The episode's result JSON (:meth:`~.scoring.EpisodeScore.result`), for an agent with a pose estimate."""
        agent = self.agent
        return self.score.result(
            agent=self.unit.agent, map_seed=self.unit.map_seed, run=self.unit.run, seed=self.seed, steps=self.steps,
            agent_map_area=agent.map.explored_area(), estimate=agent.pose, goal_estimate=agent.goal if self.navigation else None,
        )  # fmt: skip


def run_episodes(units: list[Unit] | tuple[Unit, ...], live=None, record: list[bool] | None = None) -> list[dict[str, Any]]:
    """Run the episode ``units`` in lockstep (one tick: every agent's step); their results, in order.

    ``live``: a :class:`~l2m.pipeline.live.LiveServer` streaming the replay (one unit at a time);
    ``record``: per unit, whether it writes its replay (default: as its config says; a unit already done
    runs again, unrecorded, only to keep its batch's ticks as they were).
    """
    with contextlib.ExitStack() as stack:
        record = record or [True] * len(units)
        episodes = [Episode(unit, stack, live, replay=keep) for unit, keep in zip(units, record)]
        running = episodes
        while running:
            for e in running:
                e.score.observe(e.obs, e.info, sample=e.steps % e.config.coverage_every == 0)
            inputs = [e.agent.perceive(e.obs) for e in running]
            predictions = _predict(running, inputs)
            still = []
            for e, prediction in zip(running, predictions):
                action = e.agent.decide(e.obs, e.feedback if e.steps else None, prediction)
                if e.recorder is not None:
                    e.recorder.frame(e.steps, e.obs, e.feedback, e.info, action, e.agent)
                if e.step(action) or e.steps == e.budget:
                    e.close(ran_out=e.steps == e.budget)
                else:
                    still.append(e)
            running = still
    return [e.result() for e in episodes]


def _predict(episodes: list[Episode], inputs: list[np.ndarray | None]) -> list[np.ndarray | None]:
    """Each input's P(non-navigable) (H, W), None where there is none: one forward pass per model."""
    out: list[np.ndarray | None] = [None] * len(inputs)
    by_model: dict[str, list[int]] = {}
    for i, (e, x) in enumerate(zip(episodes, inputs)):
        if x is not None:
            by_model.setdefault(e.unit.model_path, []).append(i)
    for path, index in by_model.items():
        config = episodes[index[0]].config
        probs = predict_frames(path, np.stack([inputs[i] for i in index]), config.threads, config.device)  # (N, H, W)
        for i, p in zip(index, probs):
            out[i] = p
    return out


class EpisodeRecorder:
    """Feeds one episode's replay, one tick a step, at the step's log time: a frame (the sensors) every
    ``replay_every`` steps and a motion tick (the poses and the monsters) at the steps between, each with
    the step's feedback, action and events (damage, bump: what its feedback reports); the plan whenever
    it changes; the cost map in a ``costmap_window`` around the agent at every tick; the whole cost map
    at the first frame, at a re-plan at most every ``costmap_every`` steps (agents that never plan:
    every ``costmap_every``) and at the end; the affordance overlay with each frame; the end event
    (:meth:`Episode.end_kind`) with the last frame.

    A frame is :meth:`begin` (the nav topics and the sensors) then :meth:`end`
    (the action); teleop shows the begun frame while the person decides.
    """

    def __init__(self, writer: ReplayWriter, config: EvalConfig, goal: tuple | None, run: int) -> None:
        self.writer = writer
        self.config = config
        self.writer.begin_walk(run, goal)
        self._events: list[WalkEvent] = []  # the begun frame's
        self._last_costmap = -(10**9)
        self._last_plan: object = object()  # no plan seen yet: the first frame carries the whole map
        self._logged_plan: tuple[object, object] = (object(), None)  # (path, goal) last on /nav/path and /nav/goal
        self._step = 0

    def frame(self, step: int, obs, feedback, info, action: int, agent: MappingAgent) -> None:
        """Log step ``step``: what the agent sensed, the ``feedback`` of its last action, and ``action``."""
        if step % self.config.replay_every == 0:
            self.begin(step, obs, feedback, info, agent)
            self.end(action)
        else:
            self._nav(step, obs, agent, overlay=False)
            self.writer.write_motion(step, obs, feedback, info, action, step_events(step, feedback))

    def finish(self, step: int, obs, feedback, info, agent: MappingAgent, kind: str) -> None:
        """The last frame (cost map and plan included), with the walk's end event ``kind``."""
        self._last_costmap, self._last_plan, self._logged_plan = -(10**9), object(), (object(), None)
        self.begin(step, obs, feedback, info, agent)
        self.end(None, kind)

    def begin(self, step: int, obs, feedback, info, agent: MappingAgent) -> None:
        self._nav(step, obs, agent, overlay=True)
        self.writer.begin_frame(step, obs, feedback, info)
        self._step, self._events = step, step_events(step, feedback)

    def _nav(self, step: int, obs, agent: MappingAgent, overlay: bool) -> None:
        gmap, grid = agent.map, agent.map.grid
        max_cost = 1.0 + self.config.agent.map.hazard_cost
        # The whole map at a re-plan (an agent that never plans: on the interval alone), at most every costmap_every.
        replanned = agent.path is None or agent.path is not self._last_plan
        full = replanned and step - self._last_costmap >= self.config.costmap_every
        if full:
            self._last_costmap, self._last_plan = step, agent.path
        plan = None
        if agent.path is not self._logged_plan[0] or agent.goal != self._logged_plan[1]:
            plan = self._logged_plan = (agent.path, agent.goal)
        window = grid.window(agent.pose[:2], self.config.costmap_window / 2.0)
        if full:
            costmap = (gmap.cost_map(), gmap.known | gmap.hazard_known, grid.origin, grid.cell_size, max_cost)
        else:  # the local window alone, fused on that window: the whole map's fusion cost 1.4 ms a step
            r0, c0, r1, c1 = window
            known = gmap.known[r0:r1, c0:c1] | gmap.hazard_known[r0:r1, c0:c1]
            origin = (grid.origin[0] + c0 * grid.cell_size, grid.origin[1] + r0 * grid.cell_size)
            costmap, window = (gmap.cost_window(r0, c0, r1, c1), known, origin, grid.cell_size, max_cost), (0, 0, r1 - r0, c1 - c0)
        affordance = None if agent.affordance_map is None or not overlay else (obs.rgb, agent.affordance_map)
        self.writer.write_nav(plan=plan, costmap=costmap, affordance=affordance, local_window=window, full_costmap=full)

    def end(self, action: int | None, end_kind: str | None = None) -> None:
        """End the begun frame with ``action`` (None: the walk's last frame, with the event ``end_kind``)."""
        ending = [] if end_kind is None else [WalkEvent(self._step, end_kind)]
        self.writer.end_frame(action, self._events + ending)
