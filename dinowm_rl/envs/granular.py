"""Granular: gather about a hundred particles into a square with a round pusher, on a pymunk table.

The paper's Granular and Rope tasks run in NVIDIA FleX with an xArm pusher (AdaptiGraph's scenes).
FleX cannot be installed here (no maintained build for current Python/CUDA, and it needs a GPU
with OpenGL), so these are our own 2-D pymunk rebuilds of the same tasks, seen from above; the
figures they yield are not the paper's. What carries over from the paper and the authors' code
(``env/deformable_env``):

* about 100 granules (their ``area: 5.0``, pitch 0.23 -> 97), the goal "gather all particles
  into a square with randomized location and size": their goal scales the pile by U(0.6, 0.9)
  and shifts it by up to 1 unit per axis (1 unit ~ 10 cm); ours places the particles inside a
  square of side ``sqrt(n) * 0.23 * U(0.6, 0.9)`` at a random centre;
* the score: the chamfer distance between the particle sets (:mod:`dinowm_rl.envs.chamfer`).

**The action differs.** FleX's action is a whole push ``[x_start, z_start, x_end, z_end]``: the
arm lifts, lowers at the start, sweeps to the end and settles, several seconds of simulation per
action. Ours is a bounded 2-D displacement of a pusher that stays on the table (10 Hz control,
like PushT), so one push is a few steps (``frameskip`` 5 tokens are about one stroke) and the
pusher cannot lift over the particles: it goes round them. This keeps steps cheap (the world
model sees every frame) and lets the same planners and explorers run as on PushT.

Physics: particles are quasi-static (``space.damping = 0``: table friction stops whatever is not
pushed), the pusher is a heavy dynamic disc whose velocity is set every substep (velocity
control, so it is force-limited: a pile jammed against a wall stops it) and which stays inside
the walls. Every control step ends with all bodies at rest, so a state is positions only.
What Rope (:mod:`dinowm_rl.envs.rope`) shares (the table, the pusher, the renderer and the
stroke explorer) is in :mod:`dinowm_rl.envs.tabletop`.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk

from dinowm_rl.envs.base import StatePolicy, to_numpy
from dinowm_rl.envs.tabletop import (COLOR_TABLE, PILE_PITCH, SIM_DT, TABLE_HALF,
                                     BodyArrays, DiscCanvas, StrokeExplorer, TabletopPushEnv, add_pusher,
                                     drive_pusher, new_table_space, scatter_points, unit)

COLOR_PARTICLE = (120, 72, 40)
#: Default success threshold (chamfer distance, table units): below it the particles fill the goal
#: square: re-drawn inside the same square they score 0.02-0.12; inside one 1.2x larger, or shifted by 0.3
#: (a fifth of its side), 0.12-0.3.
GRANULAR_SUCCESS_THRESHOLD = 0.15


class GranularEnv(TabletopPushEnv):
    """Granular: ``n_particles`` round particles and a pusher on a square table (see module doc).

    State (2 + 2 n): ``[pusher_x, pusher_y, x_1, y_1, ..., x_n, y_n]`` in table units (the table
    is [-2, 2]^2). Proprio (2,): the pusher's position. Action (2,): its displacement per control
    step. Evaluation episodes (:meth:`sample_episode`): the particles scattered, and the goal the
    same particles inside a random square; scored by the chamfer distance.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        n_particles: particles on the table (the paper's scene has about 100).
        action_max: bound of each displacement coordinate per control step (0.1 s), table units.
        particle_radius: particle radius, table units.
        pusher_radius: pusher radius, table units.
        pusher_mass: in particle masses; the heavier, the less a pile slows the pusher down.
        success_threshold: success when the chamfer distance is below it, table units.

    Examples:
        >>> env = GranularEnv(render_size=32, seed=0, n_particles=20)
        >>> env.action_dim, env.proprio_dim, env.state_dim
        (2, 2, 42)
        >>> start, goal = env.sample_episode(np.random.default_rng(0))
        >>> env.score(goal, goal)
        {'success': True, 'chamfer_dist': 0.0}
        >>> env.score(goal, start)["success"]
        False
    """

    def __init__(self, render_size: int = 224, seed: int | None = None, n_particles: int = 100,
                 action_max: float = 0.25, particle_radius: float = 0.06, pusher_radius: float = 0.15,
                 pusher_mass: float = 50.0, success_threshold: float = GRANULAR_SUCCESS_THRESHOLD, **kwargs):
        if isinstance(n_particles, bool) or not isinstance(n_particles, (int, np.integer)) or n_particles < 1:
            raise ValueError(f"env.n_particles must be a positive int, got {n_particles!r}")
        if not 0 < float(particle_radius) < 0.2:
            raise ValueError(f"env.particle_radius must be in (0, 0.2) table units, got {particle_radius!r}")
        packing = n_particles * math.pi * particle_radius**2 / (2 * TABLE_HALF - 0.4) ** 2
        if packing > 0.25:
            raise ValueError(f"env.n_particles={n_particles} of radius {particle_radius} cover {packing:.0%} of the "
                             f"table; at most 25% can be scattered: use fewer or smaller particles")
        super().__init__(render_size, seed, action_max, pusher_radius, pusher_mass, success_threshold, **kwargs)
        self.n_particles, self.particle_radius = int(n_particles), float(particle_radius)
        self._space = space = new_table_space()
        space.damping = 0.0  # quasi-static: a particle moves only in the substep it is pushed
        # Contacts are cached (warm-started) only while they last, and a spatial hash is rebuilt from
        # positions every substep: after set_state's parking step (see there) nothing but the
        # positions decides what happens next.
        space.collision_persistence = 1
        space.use_spatial_hash(5 * self.particle_radius, 1000)
        self._pusher = add_pusher(space, self.pusher_radius, self.pusher_mass)
        bodies = [self._pusher]
        for _ in range(self.n_particles):
            body = pymunk.Body(1.0, math.inf)
            shape = pymunk.Circle(body, self.particle_radius)
            shape.friction = 0.3
            space.add(body, shape)
            bodies.append(body)
        self._arrays = BodyArrays(space, bodies)
        self._at_rest = np.zeros((len(bodies), 2))
        # far off the table and 1 unit apart: no body touches another while parked
        self._parking = np.stack([1e3 + np.arange(len(bodies), dtype=np.float64), np.full(len(bodies), 1e3)], axis=1)
        self._canvas = DiscCanvas(self.render_size, COLOR_TABLE, max(self.pusher_radius, self.particle_radius)
                                  * self._px_per_unit + 1)
        self._state = np.zeros(2 + 2 * self.n_particles, dtype=np.float32)
        self._finish_init(action_dim=2, proprio_dim=2, state_dim=2 + 2 * self.n_particles)

    # ------------------------------------------------------------------------------ state
    def get_state(self) -> np.ndarray:
        """``[pusher_xy, particle_xy...]``, float32 (2 + 2 n,)."""
        return self._state.copy()

    def set_state(self, state) -> None:
        """Place the pusher and the particles at ``state``, everything at rest.

        First one substep with every body parked apart, off the table: it drops pymunk's cached
        contacts (with ``collision_persistence = 1``, those not touched in a step), so that the
        same state and actions give the same trajectory whatever came before.
        """
        s = self._state_array(state)
        self._arrays.set("velocity", self._at_rest)
        self._arrays.set("position", self._parking)
        self._space.step(SIM_DT)
        self._arrays.set("position", s.reshape(-1, 2))
        self._state = s.astype(np.float32)

    def _apply_action(self, action: np.ndarray) -> None:
        drive_pusher(self._space, self._pusher, self.pusher_radius, action)
        self._state = self._arrays.get("position").ravel().astype(np.float32)
        self._arrays.set("velocity", self._at_rest)  # control steps end at rest: a state is positions

    def object_points(self, state) -> np.ndarray:
        """The particles (..., n, 2) of states (..., 2 + 2 n)."""
        s = to_numpy(state)
        return s[..., 2:].reshape(*s.shape[:-1], -1, 2)

    # ----------------------------------------------------------------------------- sampling
    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """Particles scattered in a random square about 1-1.3x the paper's pile, pusher clear of them."""
        n, r = self.n_particles, self.particle_radius
        room = TABLE_HALF - r - 0.05
        side = min(math.sqrt(n) * PILE_PITCH * rng.uniform(1.0, 1.3), 2 * room)
        centre = rng.uniform(-(room - side / 2), room - side / 2, size=2)
        particles = scatter_points(rng, n, centre - side / 2, centre + side / 2, 2 * r + 0.01)
        pusher = self._free_pusher_position(rng, particles, self.pusher_radius + r + 0.02)
        return np.concatenate([pusher, particles.ravel()]).astype(np.float32)

    def goal_square(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """A random goal square: centre (2,) and side, ``sqrt(n) * 0.23 * U(0.6, 0.9)`` (the paper's
        0.6-0.9 scaling of its pile), never too small to hold the particles on a grid."""
        n, r = self.n_particles, self.particle_radius
        cells = math.ceil(math.sqrt(n))
        side = max(math.sqrt(n) * PILE_PITCH * rng.uniform(0.6, 0.9), cells * 2.1 * r)
        room = TABLE_HALF - 0.1 - side / 2
        return rng.uniform(-room, room, size=2), side

    def gathered_particles(self, rng: np.random.Generator, centre: np.ndarray, side: float) -> np.ndarray:
        """The particles (n, 2) placed inside the square: one per random cell of a grid, jittered
        inside their cells (so never overlapping)."""
        n, r = self.n_particles, self.particle_radius
        cells = math.ceil(math.sqrt(n))
        cell = side / cells
        chosen = rng.choice(cells * cells, size=n, replace=False)
        grid = np.stack([chosen % cells, chosen // cells], axis=1) + 0.5  # (n, 2) cell centres, in cells
        jitter = rng.uniform(-1.0, 1.0, size=(n, 2)) * max(0.95 * (cell / 2 - r), 0.0)
        return centre - side / 2 + grid * cell + jitter

    def sample_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Start: :meth:`sample_state`. Goal: the particles gathered into :meth:`goal_square`, the
        pusher somewhere outside the square."""
        start = self.sample_state(rng)
        centre, side = self.goal_square(rng)
        particles = self.gathered_particles(rng, centre, side)
        lo = -TABLE_HALF + self.pusher_radius
        for _ in range(1000):
            pusher = rng.uniform(lo, -lo, size=2)
            if np.max(np.abs(pusher - centre)) > side / 2 + self.pusher_radius + 0.05:
                break
        goal = np.concatenate([pusher, particles.ravel()]).astype(np.float32)
        return start, goal

    # -------------------------------------------------------------------------- render, explore
    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3): particles as dots, a blue pusher.

        Examples:
            >>> GranularEnv(render_size=48, seed=0).render().shape
            (48, 48, 3)
        """
        canvas, k = self._canvas, self._px_per_unit
        particles = canvas.coverage(self._to_px(self._state[2:].reshape(-1, 2)), self.particle_radius * k)
        return canvas.frame([(particles, COLOR_PARTICLE), self._pusher_layer(canvas, self._state)])

    def make_explorer(self, seed: int) -> StatePolicy:
        """Pushing strokes through the particles (:class:`GranularExplorer`) for one trajectory.

        Examples:
            >>> env = GranularEnv(render_size=16, seed=0, n_particles=30)
            >>> env.rollout(8, env.make_explorer(seed=0))["action"].shape
            torch.Size([8, 2])
        """
        return StatePolicy(GranularExplorer(np.random.default_rng(seed), self.action_max, self.pusher_radius,
                                            self.particle_radius))


class GranularExplorer(StrokeExplorer):
    """Strokes through a particle: often one far from the pile's median, often towards the median
    (gathering pushes that make compact piles, like the goals), otherwise in a random direction."""

    def __init__(self, rng, action_max: float, pusher_radius: float, particle_radius: float):
        super().__init__(rng, action_max, pusher_radius)
        self.particle_radius = particle_radius

    def anchors(self, state: np.ndarray) -> np.ndarray:
        return state[2:].reshape(-1, 2).astype(np.float64)

    def aim(self, state, anchors):
        rng = self.rng
        centre = np.median(anchors, axis=0)
        spread = np.linalg.norm(anchors - centre, axis=1)  # (n,)
        if rng.random() < 0.5 and spread.sum() > 0:
            index = int(rng.choice(len(anchors), p=spread / spread.sum()))
        else:
            index = int(rng.integers(len(anchors)))
        inward = centre - anchors[index]
        if rng.random() < 0.6 and np.linalg.norm(inward) > 1e-6:
            direction = unit(math.atan2(inward[1], inward[0]) + rng.uniform(-0.5, 0.5))
        else:
            direction = unit(rng.uniform(-math.pi, math.pi))
        standoff = self.pusher_radius + self.particle_radius + rng.uniform(0.05, 0.3)
        return index, direction, standoff, rng.uniform(0.3, 1.0)


class RandomCountGranularEnv(GranularEnv):
    """GranularRandom: :class:`GranularEnv` evaluated with a particle count it was not trained on.

    The paper trains on Granular's ~100 particles and tests on scenes with fewer than half as
    many (the authors' scene file's alternative ``area: 1.5`` gives 29). The counts come from the
    env yaml: ``n_particles`` for training and ``eval_options: {n_particles: ...}`` for evaluation;
    the state size follows the count, the world model sees only pixels and the pusher.

    Examples:
        >>> env = RandomCountGranularEnv(render_size=16, seed=0, n_particles=30)
        >>> env.state_dim, env.metric
        (62, 'chamfer')
    """
