"""Rope: push a rope lying on a table into a goal pose with a round pusher, in pymunk.

The paper's Rope runs in NVIDIA FleX (an xArm with a stick pushing a soft rope; AdaptiGraph's
scene). FleX cannot be installed here, so this is our own 2-D pymunk rebuild, seen from above
(see :mod:`dinowm_rl.envs.granular` for the shared table, pusher, action and renderer, and why
the action is a per-step displacement instead of FleX's whole push). What carries over from the
paper and the authors' code (``env/deformable_env``, ``conf/env/rope.yaml``):

* a rope 2.5 units long (``rope_length: 2.5``; 1 unit ~ 10 cm), fairly stiff (``stiffness: 0.8``);
* evaluation goals: the start rope rotated by up to 90 degrees and shifted by up to 1 unit per
  axis (their ``transfer_state``: U(0, 90) degrees, U(-1, 1) shift); ours rotate about the rope's
  centre (theirs about the table's origin) and keep the rope on the table;
* the score: the chamfer distance between rope points, here the links' centres.

The rope is a chain of capsules joined by pivots, with damped rotary springs between neighbours
for bending stiffness. The springs' rest angles are reset to the rope's bends at the start of
every control step: the rope resists bending while it is pushed and keeps the shape a push leaves
(a plastic rope, held by table friction), so any rope at rest stays at rest and the random starts
and goals are settled by construction. The table's drag is viscous (strong space damping) and
every control step ends at rest. Each link collides with every link but its two neighbours, so
a pushed rope folds without passing through itself; the pusher is a stick seen from above.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk

from dinowm_rl.envs.base import StatePolicy, to_numpy
from dinowm_rl.envs.tabletop import (TABLE_HALF, BodyArrays, DiscCanvas, StrokeExplorer, TabletopPushEnv,
                                     add_pusher, drive_pusher, new_table_space, unit, COLOR_TABLE)

COLOR_ROPE = (200, 55, 45)
LINK_MASS = 1.0
#: Fraction of a link's velocity kept per second (viscous table drag: 11% lost per substep).
DAMPING = 1e-5
#: Fraction of a pivot's separation left after a second: ~30% fixed per substep (pymunk's
#: default fixes 6%), so that a dragged rope does not stretch.
JOINT_ERROR_BIAS = 1e-15
#: Default success threshold (chamfer distance, table units): the rope within about 0.1 units and
#: 10 degrees of the goal pose (shifted by 0.1 it scores 0.08-0.2, less along itself; turned by 10
#: degrees about its centre, 0.1-0.22; by 20 degrees, up to 0.43).
ROPE_SUCCESS_THRESHOLD = 0.2


def chain_centres(head: np.ndarray, angles: np.ndarray, link_length: float) -> np.ndarray:
    """Centres (L, 2) of links of ``link_length`` at ``angles`` (L,), the first starting at ``head``.

    Examples:
        >>> chain_centres(np.zeros(2), np.zeros(3), 1.0)
        array([[0.5, 0. ],
               [1.5, 0. ],
               [2.5, 0. ]])
    """
    halves = 0.5 * link_length * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (L, 2)
    return head + np.cumsum(halves, axis=0) + np.cumsum(np.vstack([np.zeros((1, 2)), halves[:-1]]), axis=0)


def link_filter(index: int) -> pymunk.ShapeFilter:
    """Link ``index``'s collision filter: it collides with the pusher, the walls and every link but
    its neighbours (which overlap it at their joint). One category bit per link, modulo 32."""
    bits = pymunk.ShapeFilter.ALL_MASKS()
    for neighbour in (index - 1, index, index + 1):
        bits &= ~(1 << (neighbour % 32))
    return pymunk.ShapeFilter(categories=1 << (index % 32), mask=bits)


class RopeSim:
    """A rope and the pusher on the table: one pymunk world, rebuilt from scratch by :meth:`build`
    (a fresh space: no cached contacts or joint impulses, so a state alone decides what follows)."""

    def __init__(self, n_links: int, link_length: float, radius: float, stiffness: float,
                 pusher_radius: float, pusher_mass: float):
        self.n_links, self.link_length, self.radius, self.stiffness = n_links, link_length, radius, stiffness
        self.pusher_radius, self.pusher_mass = pusher_radius, pusher_mass

    def build(self, state: np.ndarray) -> None:
        """A new world holding ``state`` (2 + 3 L,) = ``[pusher_xy, centres_xy..., angles...]``, at rest."""
        n, half = self.n_links, self.link_length / 2
        centres = state[2:2 + 2 * n].reshape(n, 2)
        angles = state[2 + 2 * n:]
        space = new_table_space(iterations=20)
        space.damping = DAMPING
        self.pusher = add_pusher(space, self.pusher_radius, self.pusher_mass)
        self.pusher.position = (float(state[0]), float(state[1]))
        moment = pymunk.moment_for_segment(LINK_MASS, (-half, 0), (half, 0), self.radius)
        links, joints, springs = [], [], []
        for i, ((x, y), angle) in enumerate(zip(centres, angles)):
            body = pymunk.Body(LINK_MASS, moment)
            body.angle, body.position = float(angle), (float(x), float(y))
            shape = pymunk.Segment(body, (-half, 0), (half, 0), self.radius)
            shape.friction, shape.filter = 0.3, link_filter(i)
            space.add(body, shape)
            links.append(body)
        for a, b in zip(links[:-1], links[1:]):
            joints.append(pymunk.PivotJoint(a, b, (half, 0), (-half, 0)))
            joints[-1].error_bias = JOINT_ERROR_BIAS
            springs.append(pymunk.DampedRotarySpring(a, b, 0.0, self.stiffness, 0.1 * self.stiffness))
        space.add(*joints, *springs)
        self.space, self.links, self.springs = space, links, springs
        self._arrays = BodyArrays(space, [self.pusher, *links])
        self._at_rest = np.zeros((n + 1, 2))

    def step(self, action: np.ndarray) -> None:
        """One control step of the pusher; every body at rest afterwards.

        The springs' rest angles are the bends at the start of the step: the rope resists bending
        while pushed and keeps the shape a push leaves (it is plastic), so a rope at rest stays so.
        """
        angles = self._arrays.get("angle")[1:, 0]  # (L,)
        for spring, bend in zip(self.springs, angles[:-1] - angles[1:]):
            spring.rest_angle = float(bend)
        drive_pusher(self.space, self.pusher, self.pusher_radius, action)
        self._arrays.set("velocity", self._at_rest)
        self._arrays.set("angular_velocity", self._at_rest[:, :1])

    def state(self) -> np.ndarray:
        """The world as a state (2 + 3 L,), float32."""
        positions = self._arrays.get("position")  # (L + 1, 2)
        angles = self._arrays.get("angle")[1:, 0]  # (L,)
        return np.concatenate([positions.ravel(), angles]).astype(np.float32)


class RopeEnv(TabletopPushEnv):
    """Rope: a chain of ``n_links`` capsules and a pusher on a square table (see module doc).

    State (2 + 3 L): ``[pusher_x, pusher_y, x_1, y_1, ..., x_L, y_L, angle_1, ..., angle_L]``
    (link centres and angles, table units and radians, angles unwrapped). Proprio (2,): the
    pusher's position. Action (2,): its displacement per control step. Evaluation episodes
    (:meth:`sample_episode`): a random settled rope, and the goal the same rope rotated and
    shifted; scored by the chamfer distance between the link centres.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        n_links: capsules in the chain.
        rope_length: table units (the paper's 2.5).
        rope_radius: half the rope's thickness, table units.
        stiffness: bending spring constant between neighbouring links (torque per radian).
        action_max: bound of each displacement coordinate per control step (0.1 s), table units.
        pusher_radius: the pusher (a stick seen from above), table units.
        pusher_mass: in link masses.
        success_threshold: success when the chamfer distance is below it, table units.

    Examples:
        >>> env = RopeEnv(render_size=32, seed=0)
        >>> env.action_dim, env.proprio_dim, env.state_dim
        (2, 2, 62)
        >>> start, goal = env.sample_episode(np.random.default_rng(0))
        >>> env.score(goal, goal)
        {'success': True, 'chamfer_dist': 0.0}
        >>> env.score(goal, start)["success"]
        False
    """

    def __init__(self, render_size: int = 224, seed: int | None = None, n_links: int = 20, rope_length: float = 2.5,
                 rope_radius: float = 0.05, stiffness: float = 20.0, action_max: float = 0.25,
                 pusher_radius: float = 0.1, pusher_mass: float = 50.0,
                 success_threshold: float = ROPE_SUCCESS_THRESHOLD, **kwargs):
        if isinstance(n_links, bool) or not isinstance(n_links, (int, np.integer)) or n_links < 2:
            raise ValueError(f"env.n_links must be an int >= 2, got {n_links!r}")
        if not 0 < float(rope_length) <= TABLE_HALF * 1.5:
            raise ValueError(f"env.rope_length must be in (0, {TABLE_HALF * 1.5}] table units, got {rope_length!r}")
        if not 0 < float(rope_radius) < 0.2:
            raise ValueError(f"env.rope_radius must be in (0, 0.2) table units, got {rope_radius!r}")
        if not float(stiffness) >= 0:
            raise ValueError(f"env.stiffness must be >= 0, got {stiffness!r}")
        super().__init__(render_size, seed, action_max, pusher_radius, pusher_mass, success_threshold, **kwargs)
        self.n_links, self.rope_length = int(n_links), float(rope_length)
        self.rope_radius, self.stiffness = float(rope_radius), float(stiffness)
        self.link_length = self.rope_length / self.n_links
        sim_args = (self.n_links, self.link_length, self.rope_radius, self.stiffness, self.pusher_radius,
                    self.pusher_mass)
        self._sim = RopeSim(*sim_args)
        self._canvas = DiscCanvas(self.render_size, COLOR_TABLE,
                                  max(self.pusher_radius, self.rope_radius) * self._px_per_unit + 1)
        # points along each link's axis that the drawn capsules are centred on, at most a pixel and
        # half a radius apart (the summed coverage of a denser row only saturates)
        spacing = min(1.0, max(0.25, 0.5 * self.rope_radius * self._px_per_unit))
        along = max(2, math.ceil(self.link_length * self._px_per_unit / spacing) + 1)
        self._along = np.linspace(-self.link_length / 2, self.link_length / 2, along)
        self._state = np.zeros(2 + 3 * self.n_links, dtype=np.float32)
        self._finish_init(action_dim=2, proprio_dim=2, state_dim=2 + 3 * self.n_links)

    # ------------------------------------------------------------------------------ state
    def get_state(self) -> np.ndarray:
        """``[pusher_xy, centres_xy..., angles...]``, float32 (2 + 3 L,)."""
        return self._state.copy()

    def set_state(self, state) -> None:
        """Rebuild the world holding ``state``, everything at rest (about 5 ms)."""
        s = self._state_array(state)
        self._sim.build(s)
        self._state = s.astype(np.float32)

    def _apply_action(self, action: np.ndarray) -> None:
        self._sim.step(action)
        self._state = self._sim.state()

    def object_points(self, state) -> np.ndarray:
        """The link centres (..., L, 2) of states (..., 2 + 3 L)."""
        s = to_numpy(state)
        return s[..., 2:2 + 2 * self.n_links].reshape(*s.shape[:-1], self.n_links, 2)

    # ----------------------------------------------------------------------------- sampling
    def _on_table(self, centres: np.ndarray, margin: float = 0.05) -> bool:
        return bool(np.abs(centres).max() <= TABLE_HALF - self.link_length / 2 - self.rope_radius - margin)

    def _random_shape(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Link centres (L, 2) and angles (L,) of a smoothly curved rope at a random place, not
        lying across itself."""
        n, far = self.n_links, 2 * self.rope_radius + 0.02
        for _ in range(1000):
            curvature, bends = 0.0, np.empty(n - 1)
            for i in range(n - 1):  # a smoothed random walk of the bend between neighbours
                curvature = 0.8 * curvature + rng.normal(0.0, 0.08)
                bends[i] = np.clip(curvature, -0.3, 0.3)
            angles = rng.uniform(-math.pi, math.pi) + np.concatenate([[0.0], np.cumsum(bends)])
            centres = chain_centres(np.zeros(2), angles, self.link_length)
            centres += rng.uniform(-1.0, 1.0, size=2) - centres.mean(axis=0)
            gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
            apart = gaps[np.triu_indices(n, k=3)].min() >= far if n > 3 else True
            if self._on_table(centres) and apart:
                return centres, angles
        raise RuntimeError("could not draw a rope shape that fits on the table")

    def _with_pusher(self, rng: np.random.Generator, centres: np.ndarray, angles: np.ndarray) -> np.ndarray:
        clearance = self.pusher_radius + self.rope_radius + self.link_length / 2 + 0.02
        pusher = self._free_pusher_position(rng, centres, clearance)
        return np.concatenate([pusher, centres.ravel(), angles]).astype(np.float64)

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A random smooth rope shape with the pusher clear of it (at rest: see the module doc)."""
        centres, angles = self._random_shape(rng)
        return self._with_pusher(rng, centres, angles).astype(np.float32)

    def sample_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Start: :meth:`sample_state`. Goal: the same rope turned by up to 90 degrees about its
        centre and shifted by up to 1 unit per axis (the paper's), kept on the table (so at rest
        too), with the pusher moved elsewhere."""
        start = self.sample_state(rng)
        centres, angles = self.object_points(start).astype(np.float64), start[2 + 2 * self.n_links:].astype(np.float64)
        middle = centres.mean(axis=0)
        for _ in range(1000):
            turn = rng.uniform(0.0, math.pi / 2) * rng.choice([-1.0, 1.0])
            c, s = math.cos(turn), math.sin(turn)
            moved = (centres - middle) @ np.array([[c, s], [-s, c]]) + middle + rng.uniform(-1.0, 1.0, size=2)
            if self._on_table(moved):
                break
        goal = self._with_pusher(rng, moved, angles + turn).astype(np.float32)
        return start, goal

    # -------------------------------------------------------------------------- render, explore
    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3): a red rope, a blue pusher.

        Examples:
            >>> RopeEnv(render_size=48, seed=0).render().shape
            (48, 48, 3)
        """
        n, canvas = self.n_links, self._canvas
        centres = self._state[2:2 + 2 * n].reshape(n, 1, 2).astype(np.float64)
        angles = self._state[2 + 2 * n:].astype(np.float64)
        axis = np.stack([np.cos(angles), np.sin(angles)], axis=1)[:, None, :]  # (L, 1, 2)
        spine = (centres + self._along[None, :, None] * axis).reshape(-1, 2)  # (L * along, 2)
        rope = canvas.coverage(self._to_px(spine), self.rope_radius * self._px_per_unit)
        return canvas.frame([(rope, COLOR_ROPE), self._pusher_layer(canvas, self._state)])

    def make_explorer(self, seed: int) -> StatePolicy:
        """Pushes at random points along the rope (:class:`RopeExplorer`) for one trajectory.

        Examples:
            >>> env = RopeEnv(render_size=16, seed=0)
            >>> env.rollout(8, env.make_explorer(seed=0))["action"].shape
            torch.Size([8, 2])
        """
        return StatePolicy(RopeExplorer(np.random.default_rng(seed), self.action_max, self.pusher_radius,
                                        self.rope_radius, self.n_links))


def segment_distance(start: np.ndarray, end: np.ndarray, points: np.ndarray) -> float:
    """The smallest distance from ``points`` (K, 2) to the segment [start, end].

    Examples:
        >>> segment_distance(np.zeros(2), np.array([2.0, 0.0]), np.array([[1.0, 0.5], [3.0, 0.0]]))
        0.5
    """
    span = end - start
    t = np.clip((points - start) @ span / max(float(span @ span), 1e-12), 0.0, 1.0)  # (K,)
    return float(np.linalg.norm(points - (start + t[:, None] * span), axis=1).min())


class RopeExplorer(StrokeExplorer):
    """Strokes across the rope at a random link, roughly along its normal (slanted by up to
    35 degrees), mostly from the side the pusher is already on. A stroke whose approach would
    cross the rope is redrawn (up to 12 times): the paper's arm lifts between pushes, ours cannot,
    and dragging the rope on the way folds it."""

    def __init__(self, rng, action_max: float, pusher_radius: float, rope_radius: float, n_links: int):
        super().__init__(rng, action_max, pusher_radius)
        self.rope_radius, self.n_links = rope_radius, n_links

    def anchors(self, state: np.ndarray) -> np.ndarray:
        return state[2:2 + 2 * self.n_links].reshape(-1, 2).astype(np.float64)

    def aim(self, state, anchors):
        rng, pusher = self.rng, state[:2].astype(np.float64)
        spine = np.vstack([anchors, (anchors[1:] + anchors[:-1]) / 2])  # centres and (about) joints
        clearance = self.pusher_radius + self.rope_radius + 0.01
        for _ in range(12):
            index = int(rng.integers(self.n_links))
            normal = unit(float(state[2 + 2 * self.n_links + index]) + math.pi / 2)
            near_side = 1.0 if (pusher - anchors[index]) @ normal >= 0 else -1.0
            side = near_side if rng.random() < 0.8 else -near_side
            direction = unit(math.atan2(-side * normal[1], -side * normal[0]) + rng.uniform(-0.6, 0.6))
            standoff = self.pusher_radius + self.rope_radius + rng.uniform(0.05, 0.3)
            start = self._reachable(anchors[index] - direction * standoff)
            if segment_distance(pusher, start, spine) >= clearance:
                break
        return index, direction, standoff, rng.uniform(0.2, 1.0)
