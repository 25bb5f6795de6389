"""The episode API: a circular agent with a camera, in a pymunk world, in the spirit of Gymnasium.

    env = Env(generate_map(7))
    obs, info = env.reset(seed=0)
    obs, feedback, info = env.step(FORWARD)

Actions: ``forward`` (0.25 m), ``left`` / ``right`` (15 degrees); one step is
0.1 s of simulated time. Observations are what the agent senses (RGB, noisy
range depth, noisy odometry); :class:`Feedback` is its proprioception (damage,
bump, health); :class:`StepInfo` is ground truth for logging and scoring, never
for deciding. The episode never ends by itself: the caller decides when.

Physics: the agent is a dynamic pymunk circle given a velocity command at the
start of each action. Walls have no friction, so the agent slides along them; barrels and
ledges have high friction, so it stops dead against them. Monsters are kinematic
circles whose steering is computed for all of them at once in numpy: they wander,
and chase the agent within ``monster_chase_range``.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from .camera import PinholeCamera
from .render import Renderer
from .types import ACTIONS, FORWARD, LEFT, RIGHT, EnvConfig, Feedback, Observation, StepInfo
from .world import AGENT_RADIUS, BARREL_RADIUS, GRID_RES, LAVA_DAMAGE, MONSTER_DAMAGE, MONSTER_RADIUS, Floor, WorldMap

STEP_SECONDS = 0.1  # simulated time per action
SUBSTEPS = 2  # physics substeps per action: 12.5 cm each at full speed, half the body radius: no tunnelling
CONTACT_SLACK = 0.05  # m, monster contact counts within this gap
NOISE_BANK = 1 << 18  # depth noise factors drawn once per Env; each frame reads a window at a random offset
OPEN_AHEAD = (1.0, 2.0)  # m: a random start faces floor the body fits on at these distances
SHOVE_RANGE = 2.0  # m, only monsters this close to the agent need a physics body update


class Env:
    """One map, one agent. Build it once per map; ``reset`` as often as you like."""

    metadata = {"actions": ACTIONS, "step_seconds": STEP_SECONDS}

    def __init__(self, world: WorldMap, config: EnvConfig = EnvConfig()) -> None:
        self.world = world
        self.config = config
        self.camera = PinholeCamera(config.width, config.height, config.hfov_deg, config.camera_height)
        self.renderer = Renderer(world, self.camera, config.max_depth)
        self._space = self._build_space()
        self._agent, self._monster_bodies = self._new_bodies()
        # Where the agent may start a random walk: passable, off lava, 0.5 m from everything.
        roomy = world.passable & (world.floor != Floor.LAVA)
        self._start_cells = np.flatnonzero(roomy)
        self._monster_ok_flat = (world.passable & (world.floor != Floor.LAVA)).ravel()
        self._rng = np.random.default_rng()  # unseeded until reset(seed=...), as in Gymnasium
        bank_rng = np.random.default_rng([world.seed, 0xD5])
        self._noise_bank = 1.0 + config.depth_noise * bank_rng.standard_normal(NOISE_BANK, dtype=np.float32)
        self._monsters = np.zeros((0, 2), np.float32)
        self._monster_heading = np.zeros(0, np.float32)
        self._odom = (0.0, 0.0, 0.0)
        self._health = config.health
        self._step = 0

    # -- Gymnasium-style API -------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Observation, StepInfo]:
        """Start an episode. options: ``{"pose": (x, y, theta)}`` or ``{"random_start": True}``."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        if "pose" in options:
            x, y, th = (float(v) for v in options["pose"])
        elif options.get("random_start"):
            x, y, th = self._random_start()
        else:
            x, y, th = self.world.start
        spawns = self.world.monster_spawns if self.config.monsters else np.zeros((0, 2), np.float32)
        self._monsters = spawns.astype(np.float32).copy()
        self._monster_heading = self._rng.uniform(-math.pi, math.pi, size=len(spawns)).astype(np.float32)
        self._reset_bodies(x, y, th)
        self._was_near = np.zeros(len(spawns), dtype=bool)
        self._odom = (x, y, th)
        self._health = self.config.health
        self._step = 0
        obs, info = self._observe("")
        return obs, info

    def step(self, action: int) -> tuple[Observation, Feedback, StepInfo]:
        """Apply one action (0 forward, 1 left, 2 right) for 0.1 s."""
        if action not in (FORWARD, LEFT, RIGHT):
            raise ValueError(f"action must be 0 (forward), 1 (left) or 2 (right), got {action!r}")
        cfg = self.config
        body = self._agent
        x0, y0 = body.position
        th0 = body.angle
        self._move_monsters()
        dth = 0.0 if action == FORWARD else (cfg.turn_step if action == LEFT else -cfg.turn_step)
        body.angle = th0 + dth
        speed = cfg.forward_step / STEP_SECONDS if action == FORWARD else 0.0
        v = (speed * math.cos(th0), speed * math.sin(th0))
        # Set the command once: pymunk integrates positions before it solves contacts,
        # so re-imposing the velocity every substep would push the body into walls.
        body.velocity = v
        # A turning agent stands still: only a monster close by can move it.
        if action == FORWARD or self._was_near.any():
            for _ in range(SUBSTEPS):
                self._space.step(STEP_SECONDS / SUBSTEPS)
        body.velocity = (0.0, 0.0)
        x1, y1 = body.position
        moved = math.hypot(x1 - x0, y1 - y0)
        bump = action == FORWARD and moved < cfg.bump_fraction * cfg.forward_step

        self._integrate_odometry(x1 - x0, y1 - y0, dth)
        damage, source = self._damage(x1, y1)
        self._health -= damage
        self._step += 1
        obs, info = self._observe(source)
        return obs, Feedback(damage=damage, bump=bump, health=self._health), info

    # -- internals -------------------------------------------------------------------

    def _random_start(self) -> tuple[float, float, float]:
        """A random pose off lava with room ahead, so a walk starts with floor in view."""
        w = self.world.shape[1]
        for _ in range(64):
            cy, cx = divmod(int(self._start_cells[self._rng.integers(0, len(self._start_cells))]), w)
            x, y, th = (cx + 0.5) * GRID_RES, (cy + 0.5) * GRID_RES, float(self._rng.uniform(-math.pi, math.pi))
            ahead = [self.world.cell_of(x + d * math.cos(th), y + d * math.sin(th)) for d in OPEN_AHEAD]
            if all(self.world.passable[iy, ix] for iy, ix in ahead):
                break
        return x, y, th

    def _reset_bodies(self, x: float, y: float, th: float) -> None:
        """Place a fresh agent and fresh monsters. Reusing the old bodies would carry over
        pymunk's cached contacts and the position-correction velocity of the last step:
        an episode must not depend on the one before it."""
        for body in [self._agent, *self._monster_bodies]:
            self._space.remove(body, *body.shapes)
        self._agent, self._monster_bodies = self._new_bodies()
        self._agent.position = (x, y)
        self._agent.angle = th
        for body, (mx, my) in zip(self._monster_bodies, self._monsters):
            body.position = (float(mx), float(my))

    def _build_space(self):
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 0.002  # m of overlap tolerated
        space.collision_bias = 1e-20  # resolve overlap at once, so the body never creeps into walls
        static = space.static_body
        shapes = []
        for x0, y0, x1, y1 in self.world.walls:
            seg = pymunk.Segment(static, (float(x0), float(y0)), (float(x1), float(y1)), 0.0)
            seg.friction = 0.0  # slide along walls
            shapes.append(seg)
        ledges = self.world.ledges.reshape(-1, 4, 4)  # each ledge is a box outline of 4 segments
        for box in ledges:
            xs, ys = box[:, [0, 2]].ravel(), box[:, [1, 3]].ravel()
            poly = pymunk.Poly.create_box_bb(static, pymunk.BB(float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())))
            poly.friction = 1.0  # stop dead against low obstacles
            shapes.append(poly)
        for bx, by in self.world.barrels:
            circ = pymunk.Circle(static, BARREL_RADIUS, (float(bx), float(by)))
            circ.friction = 1.0
            shapes.append(circ)
        space.add(*shapes)
        return space

    def _new_bodies(self) -> tuple[pymunk.Body, list[pymunk.Body]]:
        """The agent (dynamic) and the monsters (kinematic), as fresh pymunk bodies in the space."""
        agent = pymunk.Body(1.0, float("inf"))
        agent_shape = pymunk.Circle(agent, AGENT_RADIUS)
        agent_shape.friction = 1.0
        self._space.add(agent, agent_shape)
        monsters = []
        for _ in range(len(self.world.monster_spawns) if self.config.monsters else 0):
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            shape = pymunk.Circle(body, MONSTER_RADIUS)
            shape.friction = 0.5
            self._space.add(body, shape)
            monsters.append(body)
        return agent, monsters

    def _sync_monster_bodies(self, which: np.ndarray) -> None:
        """Move the kinematic bodies of the monsters selected by ``which`` (M,) bool to their positions."""
        for k in np.flatnonzero(which):
            self._monster_bodies[k].position = (float(self._monsters[k, 0]), float(self._monsters[k, 1]))

    def _move_monsters(self) -> None:
        """Wander, or chase within range; all monsters at once. Blocked moves turn the monster."""
        n = len(self._monsters)
        if n == 0:
            return
        cfg = self.config
        ax, ay = self._agent.position
        m = self._monsters
        dx, dy = ax - m[:, 0], ay - m[:, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        chase = dist < cfg.monster_chase_range
        noise = self._rng.standard_normal(2 * n).astype(np.float32)
        heading = np.where(chase, np.arctan2(dy, dx), self._monster_heading + 0.35 * noise[:n])
        # Chasers stop at contact instead of overlapping the agent.
        step = np.where(chase, np.minimum(cfg.monster_speed, np.maximum(dist - (AGENT_RADIUS + MONSTER_RADIUS), 0.0)), cfg.monster_speed)
        nx, ny = m[:, 0] + step * np.cos(heading), m[:, 1] + step * np.sin(heading)
        # Monsters live inside the map (spawned on passable cells, never moved onto others).
        ok = np.take(self._monster_ok_flat, (ny * (1.0 / GRID_RES)).astype(np.int32) * self.world.shape[1] + (nx * (1.0 / GRID_RES)).astype(np.int32))
        m[:, 0] = np.where(ok, nx, m[:, 0])
        m[:, 1] = np.where(ok, ny, m[:, 1])
        # A blocked monster turns a quarter circle, left or right at random.
        self._monster_heading = np.where(ok, heading, heading + np.copysign(math.pi / 2, noise[n:])).astype(np.float32)
        near = dist < SHOVE_RANGE
        self._sync_monster_bodies(near | self._was_near)  # bodies that just left range get their final position
        self._was_near = near

    def _integrate_odometry(self, dx: float, dy: float, dth: float) -> None:
        """Dead reckoning from the true motion, with multiplicative noise on distance and rotation."""
        sigma = self.config.odom_noise
        n_dist, n_rot = self._rng.normal(0.0, sigma, size=2)
        x, y, th = self._odom
        true_th = self._agent.angle - dth
        dist = math.hypot(dx, dy) * (1.0 + n_dist)
        # the motion's direction relative to the heading, replayed in the estimated heading
        rel = math.atan2(dy, dx) - true_th if dist > 0 else 0.0
        x += dist * math.cos(th + rel)
        y += dist * math.sin(th + rel)
        th = math.remainder(th + dth * (1.0 + n_rot), math.tau)
        self._odom = (x, y, th)

    def _damage(self, x: float, y: float) -> tuple[float, str]:
        sources = []
        damage = 0.0
        if self.world.floor_at(x, y) == Floor.LAVA:
            damage += LAVA_DAMAGE
            sources.append("lava")
        if len(self._monsters):
            dist = np.hypot(self._monsters[:, 0] - x, self._monsters[:, 1] - y)
            n_touch = int((dist <= AGENT_RADIUS + MONSTER_RADIUS + CONTACT_SLACK).sum())
            if n_touch:
                damage += MONSTER_DAMAGE * n_touch
                sources.append("monster")
        return damage, "+".join(sources)

    def _observe(self, damage_source: str) -> tuple[Observation, StepInfo]:
        x, y = self._agent.position
        th = math.remainder(self._agent.angle, math.tau)
        pose = (float(x), float(y), float(th))
        rgb, depth, nav = self.renderer.render(pose, self._monsters)
        if self.config.depth_noise > 0:
            # A window at a random offset into this map's bank of noise factors:
            # 40x cheaper than drawing a fresh normal per pixel every step.
            off = int(self._rng.integers(0, len(self._noise_bank) - depth.size))
            depth *= self._noise_bank[off : off + depth.size].reshape(depth.shape)
            np.minimum(depth, self.config.max_depth, out=depth)
        obs = Observation(rgb=rgb, depth=depth, odometry=self._odom)
        info = StepInfo(step=self._step, true_pose=pose, navigability=nav, monsters=self._monsters.copy(), damage_source=damage_source)
        return obs, info
