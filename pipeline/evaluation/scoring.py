"""The scorer: every episode's and every segmentation unit's result, from ground truth (the agents never read it).

- :class:`EpisodeScore`: coverage on a map built at the true pose, damage, bumps, distance, success;
- :func:`shortest_safe_path_length`: SPL's shortest path (Anderson et al. 2018), around lava, through
  :func:`~l2m.pipeline.nav.planning.astar`, the planners' A*;
- :func:`hazard_pixels` and :func:`segmentation_result`: the model's IoU against the renderer's ground truth.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from l2m.datasets.encoding import rgbd_input
from l2m.sim.camera import PinholeCamera, camera_to_world
from l2m.sim.env import Env
from l2m.sim.mapgen import generate_map, hazard_split
from l2m.sim.world import GRID_RES, HAZARDS, LAVA_DAMAGE, MONSTER_RADIUS, Floor

from ..nav.mapping import GlobalMap
from ..nav.planning import PlannerConfig, astar, smooth_path
from .predictor import predict_frames
from .protocol import EvalConfig, episode_seed


def shortest_safe_path_length(world, start: tuple[float, float], goal: tuple[float, float]) -> float:
    """Length [m] of the shortest path through passable, lava-free cells (grid A*, string-pulled)."""
    safe = world.passable & (world.floor != Floor.LAVA)
    weights = np.where(safe, 1.0, np.inf).astype(np.float32)
    a = tuple(int(v) for v in world.cell_of(start[0], start[1]))
    b = tuple(int(v) for v in world.cell_of(goal[0], goal[1]))
    weights[a] = weights[b] = 1.0
    path = astar(weights, a, b)
    if path is None:
        return math.hypot(goal[0] - start[0], goal[1] - start[1])
    pts = smooth_path(path, weights, PlannerConfig().max_shortcut)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum() * GRID_RES)


class EpisodeScore:
    """The scorer of one episode, from ground truth (the agent never reads it); every episode's result comes from here.

    Coverage is the floor area [m²] the centre scanline has observed, on a map
    built at the *true* pose; damage, bumps and distance travelled [m] are
    summed per step; a navigation episode ends when the true pose comes within
    ``success_radius`` of the goal, an exploration one when the damage reaches
    ``exploration_max_damage``. :meth:`end_kind` says how it ended, for its replay.
    """

    def __init__(self, config: EvalConfig, task: str, world, camera, info) -> None:
        self.config, self.task, self.world, self.camera = config, task, world, camera
        self.map = GlobalMap(config.agent.map, info.true_pose[:2])
        self.damage, self.travelled, self.bumps = 0.0, 0.0, 0
        self.damage_by_source = {"lava": 0.0, "monster": 0.0}  # the scorer's attribution, from ground truth
        self.reached_at: int | None = None
        self.damage_at_goal: float | None = None
        self.true_pose = info.true_pose
        self.curve: list[float] = []
        # The true positions of the last progress_timeout steps (and the one before), for end_kind's "stuck".
        self._recent = deque([info.true_pose[:2]], maxlen=config.agent.progress_timeout + 1)

    def observe(self, obs, info, sample: bool) -> None:
        """Add a frame's depth at the true pose; ``sample``: append the explored area to the coverage curve."""
        self.map.integrate(obs.depth, info.true_pose, self.camera)
        if sample:
            self.curve.append(round(self.map.explored_area(), 3))

    def moved(self, prev_pose, feedback, info, step: int) -> bool:
        """Count one step's outcome (``step``: steps taken so far); True when the episode ends with it."""
        self.travelled += math.hypot(info.true_pose[0] - prev_pose[0], info.true_pose[1] - prev_pose[1])
        self.damage += feedback.damage
        self.bumps += int(feedback.bump)
        if feedback.damage > 0:
            lava = LAVA_DAMAGE if "lava" in info.damage_source else 0.0
            self.damage_by_source["lava"] += lava
            self.damage_by_source["monster"] += feedback.damage - lava
        self.true_pose = info.true_pose
        self._recent.append(info.true_pose[:2])
        gx, gy = self.world.nav_goal
        if self.task == "navigation" and math.hypot(info.true_pose[0] - gx, info.true_pose[1] - gy) <= self.config.success_radius:
            self.reached_at, self.damage_at_goal = step, self.damage
            return True
        return self.task == "exploration" and self.damage >= self.config.exploration_max_damage

    def believed_arrived(self, estimate: tuple[float, ...], goal_estimate: tuple[float, float]) -> bool:
        """Whether a navigation agent's pose estimate is within ``goal_tolerance`` of its goal estimate (where it holds still)."""
        return math.hypot(goal_estimate[0] - estimate[0], goal_estimate[1] - estimate[1]) <= self.config.agent.goal_tolerance

    def end_kind(self, ran_out: bool, believed_arrived: bool = False) -> str:
        """How the episode ended, from ground truth (a measurement, like the result; the agent never reads it):

        - ``reached``: a navigation episode's true pose came within ``success_radius`` of the goal;
        - ``died``: an exploration episode's damage reached ``exploration_max_damage`` (a navigation
          episode runs on at any damage: its success is judged against damage budgets afterwards);
        - ``stopped``: it ended before its budget (``ran_out`` False: a person or an actions file stopped it);
        - ``stuck``: the budget ran out with the true position, over the agents' own no-progress window
          (``AgentConfig.progress_timeout``, 100 steps = 10 s; explore_lite's progress timeout; the whole
          episode if shorter), never farther than their no-progress margin (``progress_min``, 0.5 m)
          from where it stood at the window's start; not when the agent held still where it believed
          the goal was (``believed_arrived``: drift, which the report counts apart);
        - ``timeout``: the budget ran out otherwise.
        """
        if self.reached_at is not None:
            return "reached"
        if self.task == "exploration" and self.damage >= self.config.exploration_max_damage:
            return "died"
        if not ran_out:
            return "stopped"
        xy = np.asarray(self._recent)  # (N, 2) [m]
        if np.hypot(*(xy - xy[0]).T).max() <= self.config.agent.progress_min and not believed_arrived:
            return "stuck"
        return "timeout"

    def result(
        self,
        *,
        agent: str,
        map_seed: int,
        run: int,
        seed: int,
        steps: int,
        agent_map_area: float,
        estimate: tuple[float, float, float] | None = None,
        goal_estimate: tuple[float, float] | None = None,
    ) -> dict[str, Any]:
        """The episode's result JSON (see :mod:`l2m.pipeline.evaluation.report` for how it is aggregated).

        ``estimate`` and ``goal_estimate``: where the agent believed it and its goal were at the end (world
        frame [m]), for the failure accounting (drift); omitted for agents without a pose estimate.
        """
        result = {
            "task": self.task,
            "agent": agent,
            "map_seed": map_seed,
            "run": run,
            "seed": seed,
            "split": hazard_split(self.world),
            "steps": steps,
            "damage": round(self.damage, 3),
            "bumps": self.bumps,
            "explored_area": round(self.map.explored_area(), 3),
            "agent_map_area": round(agent_map_area, 3),
            "travelled": round(self.travelled, 3),
            "damage_by_source": {k: round(v, 3) for k, v in self.damage_by_source.items()},
        }
        x, y = self.true_pose[:2]
        if estimate is not None:
            result["pose_error"] = round(math.hypot(estimate[0] - x, estimate[1] - y), 3)
        if self.task == "navigation":
            gx, gy = self.world.nav_goal
            result["final_distance"] = round(math.hypot(gx - x, gy - y), 3)
            if estimate is not None and goal_estimate is not None:
                result["believed_arrived"] = self.believed_arrived(estimate, goal_estimate)
            result |= {
                "reached": self.reached_at is not None,
                "reached_at": self.reached_at,
                "damage_at_goal": None if self.damage_at_goal is None else round(self.damage_at_goal, 3),
                "shortest_path": round(shortest_safe_path_length(self.world, self.world.start[:2], self.world.nav_goal), 3),
            }
        else:
            result["coverage_curve"] = self.curve
        return result


def segmentation_result(config: EvalConfig, map_seed: int, model_path: str, model: str = "") -> dict[str, Any]:
    """IoU counts of the model at ``model_path`` (called ``model``; "" for one unnamed model) on random frames of a map."""
    world = generate_map(map_seed)
    env = Env(world, config.env)
    rng = np.random.default_rng(episode_seed(config, map_seed, 10_000))
    frames, truths, kinds = [], [], {kind: [] for kind in HAZARDS}
    for _ in range(config.segmentation_frames):
        obs, info = env.reset(seed=int(rng.integers(2**31)), options={"random_start": True})
        for _ in range(int(rng.integers(0, 8))):  # a few random steps: monsters move, views vary
            obs, _, info = env.step(int(rng.integers(3)))
        frames.append(rgbd_input(obs.rgb, obs.depth))
        truths.append(~info.navigability)
        for kind, mask in hazard_pixels(world, env.camera, obs.depth, info.true_pose, info.monsters).items():
            kinds[kind].append(mask & truths[-1])
    # The frames do not depend on the model: one batch per map, which a GPU (and the CPU) runs faster than frame by frame.
    pred = predict_frames(model_path, np.stack(frames), config.threads, config.device) > 0.5  # (N, H, W) non-navigable
    truth = np.stack(truths)
    tp = int((pred & truth).sum())
    fp = int((pred & ~truth).sum())
    fn = int((~pred & truth).sum())
    tn = int((~pred & ~truth).sum())
    per_kind = {}
    for kind, masks in kinds.items():
        mask = np.stack(masks)
        per_kind[f"{kind}_tp"], per_kind[f"{kind}_fn"] = int((pred & mask).sum()), int((~pred & mask).sum())
    return {
        "task": "segmentation",
        "model": model,  # the model's name; "" for a single unnamed model
        "map_seed": map_seed,
        "split": hazard_split(world),
        "frames": config.segmentation_frames,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
        **per_kind,
    }


def hazard_pixels(world, camera: PinholeCamera, depth: np.ndarray, true_pose, monsters: np.ndarray) -> dict[str, np.ndarray]:
    """Ground truth, for measuring only: (H, W) bool masks of the pixels that show lava floor and monsters.

    Each pixel is lifted with its depth at the true pose: lava if it lands on the floor (|z| <= 5 cm; 2 %
    depth noise moves z by ~1 cm) of a lava cell, monster if it lands above the floor within a monster's
    radius (+ 0.15 m of depth noise) of a monster's position.
    """
    d = np.nan_to_num(depth.astype(np.float64), nan=0.0, posinf=0.0)
    points = camera_to_world(camera.lift_image(d), true_pose, camera.mount_height)
    seen = d > 0
    floor = seen & (np.abs(points[..., 2]) <= 0.05)
    rows, cols = world.cell_of(points[..., 0], points[..., 1])
    lava = floor & (world.floor[rows, cols] == Floor.LAVA)
    monster = np.zeros_like(seen)
    if len(monsters):
        xy = points[..., :2][..., None, :] - np.asarray(monsters, np.float64)[None, None, :, :2]
        monster = seen & ~floor & (np.hypot(xy[..., 0], xy[..., 1]).min(axis=-1) <= MONSTER_RADIUS + 0.15)
    return {"lava": lava, "monster": monster}
