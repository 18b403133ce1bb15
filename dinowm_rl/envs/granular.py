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
This module also holds what Rope (:mod:`dinowm_rl.envs.rope`) shares: the table, the pusher,
the renderer and the stroke explorer.
"""
from __future__ import annotations

import abc
import math

import numpy as np
import pymunk

from dinowm_rl.envs.base import GoalEnv, StatePolicy, goal_verdict, to_numpy
from dinowm_rl.envs.chamfer import chamfer_distance

#: The table is the square [-TABLE_HALF, TABLE_HALF]^2 in table units (1 unit ~ 10 cm, FleX's scale).
TABLE_HALF = 2.0
SIM_DT = 0.01  # s per pymunk substep
SUBSTEPS = 10  # substeps per control step (10 Hz control)
CONTROL_DT = SIM_DT * SUBSTEPS
WALL_THICKNESS = 1.0  # thick slabs: a squeezed body cannot tunnel out of view
#: Granule pitch of the authors' FleX scene (granular_scale 0.2 + granular_dis 0.03); sizes piles.
PILE_PITCH = 0.23

COLOR_TABLE = (232, 222, 200)
COLOR_PARTICLE = (120, 72, 40)
COLOR_PUSHER = (65, 105, 225)  # RoyalBlue, as PushT's pusher

#: Default success threshold (chamfer distance, table units): below it the particles fill the goal
#: square: re-drawn inside the same square they score 0.02-0.12; inside one 1.2x larger, or shifted by 0.3
#: (a fifth of its side), 0.12-0.3.
GRANULAR_SUCCESS_THRESHOLD = 0.15


# ------------------------------------------------------------------------------ physics helpers
def _undamped_velocity(body, gravity, damping, dt):
    """The pusher's velocity update: no table damping (its velocity is commanded every substep)."""
    pymunk.Body.update_velocity(body, gravity, 1.0, dt)


def new_table_space(iterations: int = 10) -> pymunk.Space:
    """A gravity-free space whose walls' inner faces are the table's edges."""
    space = pymunk.Space()
    space.gravity = (0.0, 0.0)
    space.iterations = iterations
    space.collision_slop = 0.002  # pymunk's default (0.1) is meant for pixel units: here it is a particle radius
    space.collision_bias = 1e-15  # ~30% of an overlap fixed per substep (default: 6%), so piles stay apart
    h, t = TABLE_HALF, WALL_THICKNESS
    for x0, y0, x1, y1 in ((-h - t, -h - t, -h, h + t), (h, -h - t, h + t, h + t),
                           (-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t)):
        space.add(pymunk.Poly(space.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))
    return space


def add_pusher(space: pymunk.Space, radius: float, mass: float) -> pymunk.Body:
    """A non-rotating dynamic disc driven by :func:`drive_pusher`."""
    body = pymunk.Body(mass, math.inf)
    body.velocity_func = _undamped_velocity
    shape = pymunk.Circle(body, radius)
    shape.friction = 0.3
    space.add(body, shape)
    return body


def drive_pusher(space: pymunk.Space, pusher: pymunk.Body, radius: float, action: np.ndarray) -> None:
    """One control step: the velocity that covers ``action`` (its target kept on the table) in
    ``CONTROL_DT``, set again before each substep; contacts slow the pusher down, nothing else."""
    lo, hi = -TABLE_HALF + radius, TABLE_HALF - radius
    x, y = pusher.position
    velocity = ((min(max(x + action[0], lo), hi) - x) / CONTROL_DT, (min(max(y + action[1], lo), hi) - y) / CONTROL_DT)
    for _ in range(SUBSTEPS):
        pusher.velocity = velocity
        space.step(SIM_DT)


_FIELD_SIZES = {"position": 2, "velocity": 2, "angle": 1, "angular_velocity": 1}


class BodyArrays:
    """Read and write one field of many bodies as a numpy array ``(n, k)``, in a given body order.

    One C call per field through ``pymunk.batch`` where this pymunk has it (an experimental
    module), else one property access per body (``use_batch=False`` forces that path).

    Examples:
        >>> space = pymunk.Space()
        >>> bodies = [pymunk.Body(1, 1) for _ in range(3)]
        >>> space.add(*bodies)
        >>> arrays = BodyArrays(space, bodies)
        >>> arrays.set("position", np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]))
        >>> arrays.get("position")[2], tuple(bodies[1].position)
        (array([4., 5.]), (2.0, 3.0))
    """

    def __init__(self, space: pymunk.Space, bodies, use_batch: bool = True):
        self.space, self.bodies = space, list(bodies)
        self._rows = None  # native batch row of each of our bodies
        if use_batch:
            try:
                from pymunk import batch

                buffer = batch.Buffer()
                batch.get_space_bodies(space, batch.BodyFields.BODY_ID, buffer)
                native = {body_id: row for row, body_id in enumerate(memoryview(buffer.int_buf()).cast("P"))}
                self._rows = np.array([native[body.id] for body in self.bodies])
                self._n_native, self._batch, self._buffer = len(native), batch, buffer
            except (ImportError, AttributeError, KeyError):  # older pymunk: per-body access
                self._rows = None

    def _flag(self, field: str):
        return getattr(self._batch.BodyFields, field.upper())

    def _native(self, field: str) -> np.ndarray:
        self._buffer.clear()
        self._batch.get_space_bodies(self.space, self._flag(field), self._buffer)
        return np.frombuffer(self._buffer.float_buf(), dtype=np.float64).reshape(self._n_native, -1)

    def get(self, field: str) -> np.ndarray:
        """``field`` ("position", "velocity", "angle", "angular_velocity") of every body, float64 (n, k)."""
        if self._rows is not None:
            return self._native(field)[self._rows]
        return np.array([np.ravel(getattr(b, field)) for b in self.bodies], dtype=np.float64).reshape(len(self.bodies), -1)

    def set(self, field: str, values: np.ndarray) -> None:
        """Write ``values`` (n, k) into ``field`` of every body."""
        values = np.asarray(values, dtype=np.float64).reshape(len(self.bodies), _FIELD_SIZES[field])
        if self._rows is not None:
            records = self._native(field).copy()  # other bodies (the static one) keep their values
            records[self._rows] = values
            update = self._batch.Buffer()
            update.set_float_buf(records.tobytes())
            self._batch.set_space_bodies(self.space, self._flag(field), update)
            return
        for body, value in zip(self.bodies, values):
            setattr(body, field, tuple(value) if len(value) == 2 else float(value[0]))


# ----------------------------------------------------------------------------------- rendering
class DiscCanvas:
    """Frames of anti-aliased discs on a flat background, drawn with numpy at one frame size.

    Each disc adds its coverage stamp (precomputed at 4 x 4 sub-pixel offsets) into a padded
    canvas with one ``bincount``; layers are painted in order, clipped coverage as alpha.

    Examples:
        >>> canvas = DiscCanvas(8, (255, 255, 255), max_radius_px=2.0)
        >>> frame = canvas.frame([(canvas.coverage(np.array([[4.0, 4.0]]), 1.5), (0, 0, 0))])
        >>> frame.shape, int(frame[4, 4, 0]), int(frame[0, 0, 0])
        ((8, 8, 3), 0, 255)
    """

    SUB = 4  # sub-pixel offsets per axis

    def __init__(self, size: int, background, max_radius_px: float):
        self.size = int(size)
        self.pad = int(math.ceil(max_radius_px)) + 2
        self.width = self.size + 2 * self.pad
        self._background = np.empty((self.width, self.width, 3), dtype=np.uint8)
        self._background[...] = background
        self._stamps: dict[float, tuple[int, np.ndarray, np.ndarray]] = {}

    def _stamp(self, radius: float):
        if radius not in self._stamps:
            half = int(math.ceil(radius)) + 2
            if half > self.pad:
                raise ValueError(f"disc radius {radius} px exceeds the canvas's max_radius_px")
            offsets = (np.arange(self.SUB) + 0.5) / self.SUB  # sub-pixel position of the centre
            pixel = np.arange(-half, half) + 0.5  # pixel centres relative to floor(centre)
            dy = pixel[None, None, :, None] - offsets[:, None, None, None]
            dx = pixel[None, None, None, :] - offsets[None, :, None, None]
            cover = np.clip(radius + 0.5 - np.sqrt(dy**2 + dx**2), 0.0, 1.0)  # (sub_y, sub_x, n, n)
            relative = (np.arange(-half, half)[:, None] * self.width + np.arange(-half, half)[None, :]).ravel()
            self._stamps[radius] = (half, cover.reshape(self.SUB**2, -1), relative)
        return self._stamps[radius]

    def coverage(self, centres_px: np.ndarray, radius_px: float) -> np.ndarray:
        """Summed coverage (width * width,) of discs of ``radius_px`` at ``centres_px`` (N, 2) = (col, row)."""
        half, stamps, relative = self._stamp(float(radius_px))
        floor = np.floor(centres_px)
        sub = np.minimum(((centres_px - floor) * self.SUB).astype(np.int64), self.SUB - 1)  # (N, 2)
        # discs off the frame are drawn in the padding (never shown) rather than wrapped around
        cell = np.clip(floor, half - self.pad, self.size + self.pad - half).astype(np.int64) + self.pad
        index = (cell[:, 1] * self.width + cell[:, 0])[:, None] + relative[None, :]  # (N, n * n)
        weights = stamps[sub[:, 1] * self.SUB + sub[:, 0]]  # (N, n * n)
        return np.bincount(index.ravel(), weights.ravel(), self.width * self.width)

    def frame(self, layers) -> np.ndarray:
        """The frame (size, size, 3) uint8 of ``layers``: (coverage, colour) pairs, painted in order."""
        canvas = self._background.copy()
        flat = canvas.reshape(-1, 3)
        for cover, colour in layers:
            touched = np.flatnonzero(cover)
            alpha = np.minimum(cover[touched], 1.0)[:, None]
            pixels = flat[touched].astype(np.float64)
            flat[touched] = (pixels + alpha * (np.asarray(colour, dtype=np.float64) - pixels) + 0.5).astype(np.uint8)
        p = self.pad
        return canvas[p:p + self.size, p:p + self.size]


# ---------------------------------------------------------------------------- the shared base
class TabletopPushEnv(GoalEnv):
    """A walled square table seen from above with a round pusher; the base of Granular and Rope.

    State ``[pusher_x, pusher_y, ...object]`` (table units), proprio ``[pusher_x, pusher_y]``,
    action ``[dx, dy]``: the pusher's displacement over one control step, each coordinate clipped
    to ``action_max``. Subclasses build the objects, read them into the state and draw them.
    """

    metric = "chamfer"

    def __init__(self, render_size: int, seed, action_max: float, pusher_radius: float, pusher_mass: float,
                 success_threshold: float, **kwargs):
        for key, value in (("pusher_radius", pusher_radius), ("success_threshold", success_threshold),
                           ("pusher_mass", pusher_mass)):
            if not float(value) > 0:
                raise ValueError(f"env.{key} must be > 0, got {value!r}")
        if float(pusher_radius) >= TABLE_HALF / 2:
            raise ValueError(f"env.pusher_radius must be < {TABLE_HALF / 2} (table units), got {pusher_radius!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.pusher_radius = float(pusher_radius)
        self.pusher_mass = float(pusher_mass)
        self.success_threshold = float(success_threshold)
        self._px_per_unit = self.render_size / (2 * TABLE_HALF)

    def _to_px(self, points: np.ndarray) -> np.ndarray:
        """Table points (..., 2) -> pixel (col, row); x along columns, y down the rows."""
        return (np.asarray(points, dtype=np.float64) + TABLE_HALF) * self._px_per_unit

    def _pusher_layer(self, canvas: DiscCanvas, state: np.ndarray):
        return canvas.coverage(self._to_px(state[None, :2]), self.pusher_radius * self._px_per_unit), COLOR_PUSHER

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        return state[:2].copy()  # the pusher's position (2,)

    def _free_pusher_position(self, rng: np.random.Generator, points: np.ndarray, clearance: float) -> np.ndarray:
        """A uniform pusher position on the table at least ``clearance`` from every point (K, 2)."""
        lo = -TABLE_HALF + self.pusher_radius
        for _ in range(1000):
            candidate = rng.uniform(lo, -lo, size=2)
            if np.min(np.linalg.norm(points - candidate, axis=1)) >= clearance:
                return candidate
        raise RuntimeError("found no free pusher position; the objects cover the table")

    def success_thresholds(self) -> dict[str, float]:
        return {"chamfer_dist": self.success_threshold}

    @abc.abstractmethod
    def object_points(self, state) -> np.ndarray:
        """The points the chamfer distance compares, (..., K, 2), of states (..., state_dim)."""

    def score(self, goal_state, state) -> dict:
        """``chamfer_dist`` between the objects' points of goal and state (see
        :func:`~dinowm_rl.envs.chamfer.chamfer_distance`); success below ``success_threshold``."""
        distance = chamfer_distance(self.object_points(goal_state), self.object_points(state))
        return goal_verdict(distance < self.success_threshold, chamfer_dist=distance)

    def object_moved(self, first_state, last_state, min_shift: float = 0.05) -> bool:
        """Whether some object point moved more than ``min_shift`` table units (data quality)."""
        shift = np.linalg.norm(self.object_points(last_state) - self.object_points(first_state), axis=-1)
        return bool(shift.max() > min_shift)


class StrokeExplorer(abc.ABC):
    """Scripted pushes: approach a point just behind an object point, then sweep through it in a
    straight stroke; now and then a free move. Speeds, noise and lengths are redrawn per stroke.

    A callable ``explorer(state) -> action (2,)`` float32; subclasses say where the object points
    are (:meth:`anchors`) and how a stroke is aimed (:meth:`aim`).
    """

    def __init__(self, rng: np.random.Generator, action_max: float, pusher_radius: float, free_prob: float = 0.1):
        self.rng, self.action_max, self.pusher_radius, self.free_prob = rng, float(action_max), pusher_radius, free_prob
        self._phase, self._steps_left, self._anchor = "none", 0, 0
        self._direction, self._standoff, self._length = np.zeros(2), 0.0, 0.0
        self._waypoint, self._speed, self._noise = np.zeros(2), 0.0, 0.0

    @abc.abstractmethod
    def anchors(self, state: np.ndarray) -> np.ndarray:
        """The object points (K, 2) a stroke can aim at."""

    @abc.abstractmethod
    def aim(self, state: np.ndarray, anchors: np.ndarray) -> tuple[int, np.ndarray, float, float]:
        """A stroke: (anchor index, unit direction (2,), standoff behind the anchor, length past it)."""

    def _reachable(self, point: np.ndarray, margin: float = 0.0) -> np.ndarray:
        limit = TABLE_HALF - self.pusher_radius - margin
        return np.clip(point, -limit, limit)

    def _new_stroke(self, state: np.ndarray) -> None:
        rng = self.rng
        self._speed = rng.uniform(0.3, 1.0) * self.action_max
        self._noise = rng.uniform(0.0, 0.15) * self.action_max
        if rng.random() < self.free_prob:
            self._phase, self._waypoint = "free", self._reachable(rng.uniform(-TABLE_HALF, TABLE_HALF, size=2))
        else:
            self._anchor, self._direction, self._standoff, self._length = self.aim(state, self.anchors(state))
            self._phase = "approach"
        self._steps_left = int(2 * TABLE_HALF / self._speed) + 4

    def __call__(self, state: np.ndarray) -> np.ndarray:
        pusher = state[:2].astype(np.float64)
        if self._phase == "none" or self._steps_left <= 0:
            self._new_stroke(state)
        if self._phase == "approach":  # re-aimed every step: the object may have moved
            anchor = self.anchors(state)[self._anchor]
            self._waypoint = self._reachable(anchor - self._direction * self._standoff)
            if np.linalg.norm(self._waypoint - pusher) < 0.5 * self._speed + 1e-3:
                self._phase = "push"
                # strokes stop short of the walls, where objects would only be squeezed
                self._waypoint = self._reachable(anchor + self._direction * self._length, margin=0.3)
                self._steps_left = int((self._standoff + self._length) / self._speed) + 3
        elif np.linalg.norm(self._waypoint - pusher) < 1e-3:
            self._new_stroke(state)
            return self(state)
        self._steps_left -= 1
        delta = self._waypoint - pusher
        distance = float(np.linalg.norm(delta))
        step = delta if distance <= self._speed else delta * (self._speed / distance)
        action = step + self.rng.normal(0.0, self._noise + 1e-9, size=2)
        return np.clip(action, -self.action_max, self.action_max).astype(np.float32)


def unit(angle: float) -> np.ndarray:
    """The unit vector at ``angle`` radians (2,)."""
    return np.array([math.cos(angle), math.sin(angle)])


# -------------------------------------------------------------------------------------- granular
def scatter_points(rng: np.random.Generator, n: int, lo: np.ndarray, hi: np.ndarray, min_distance: float) -> np.ndarray:
    """``n`` uniform points (n, 2) in the box [lo, hi] at least ``min_distance`` apart (dart throwing)."""
    points = np.empty((0, 2))
    for _ in range(200 * n):
        candidates = rng.uniform(lo, hi, size=(16, 2))
        if len(points):
            gaps = np.linalg.norm(candidates[:, None] - points[None], axis=-1).min(axis=1)  # (16,)
            candidates = candidates[gaps >= min_distance]
        if len(candidates):
            points = np.vstack([points, candidates[:1]])
            if len(points) == n:
                return points
    raise RuntimeError(f"could not scatter {n} particles {min_distance} apart in a box of {hi - lo}")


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
