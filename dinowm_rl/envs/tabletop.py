"""The pymunk table shared by the pushing envs on deformable objects (Granular, Rope).

A square table seen from above with thick walls, a heavy round pusher under velocity control
(force-limited: a pile jammed against a wall stops it), fast reads and writes of many bodies'
positions (:class:`BodyArrays`), a numpy disc renderer (:class:`DiscCanvas`), the
:class:`TabletopPushEnv` base (proprio = pusher position, chamfer score over ``object_points``)
and the straight-stroke explorer base (:class:`StrokeExplorer`). See :mod:`dinowm_rl.envs.granular`
for why these envs are pymunk rebuilds of the paper's FleX scenes.
"""
from __future__ import annotations

import abc
import math

import numpy as np
import pymunk

from dinowm_rl.envs.base import GoalEnv, goal_verdict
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
COLOR_PUSHER = (65, 105, 225)  # RoyalBlue, as PushT's pusher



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
