"""PushT: push a T-shaped block with a round pusher, as DINO-WM's reference builds it.

Physics (pymunk, own code) follow the diffusion-policy / DINO-WM PushT: a 512 x 512 canvas with walls,
a round pusher driven by a 100 Hz PD controller, a dynamic T block, no gravity, 10 Hz actions. Actions
are *relative*: each step commands the PD target ``agent_xy + action``.

Two fixes to the reference's physics: contacts have friction (the reference sets ``body.friction = 1``,
which pymunk ignores: it reads ``shape.friction``), and the pusher's force is capped (the reference's
kinematic pusher is infinitely strong and squeezes a block that leans on a wall into it).

The block is a :class:`BlockShape` (convex polygons in the block's frame); PushT's is :data:`T_SHAPE`,
whose pose is its body origin, the middle of the top edge of its bar (the reference's convention). The
green copy of the block at (256, 256, pi/4) is only drawn, never collided with.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
import pymunk
from PIL import Image, ImageDraw

from dinowm_rl.envs.base import GoalEnv, StatePolicy, goal_verdict, to_numpy, wrap_angle

#: Side of the simulation canvas, in pixels; every state coordinate is in these units.
WORLD_SIZE = 512.0
AGENT_RADIUS = 15.0
#: T geometry in the block's local frame (y down): a 120 x 30 bar whose top edge is the body
#: origin, over a 30 x 90 stem; the standard PushT T (``scale=30``, ``length=4``).
T_BAR = ((-60.0, 0.0), (60.0, 0.0), (60.0, 30.0), (-60.0, 30.0))
T_STEM = ((-15.0, 30.0), (15.0, 30.0), (15.0, 120.0), (-15.0, 120.0))
GOAL_POSE = (256.0, 256.0, math.pi / 4)
WALL_SEGMENTS = (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))
WALL_RADIUS = 2.0
#: The walls' inner faces: the walled area is ``[WALL_INNER_LO, WALL_INNER_HI]^2``.
WALL_INNER_LO, WALL_INNER_HI = 5.0 + WALL_RADIUS, 506.0 - WALL_RADIUS

COLOR_BACKGROUND = (255, 255, 255)
COLOR_WALL = (211, 211, 211)  # LightGray
COLOR_GOAL = (144, 238, 144)  # LightGreen
COLOR_BLOCK = (119, 136, 153)  # LightSlateGray
COLOR_AGENT = (65, 105, 225)  # RoyalBlue

#: Success thresholds of the paper (state space, pixels of the 512 canvas / radians).
SUCCESS_POS_THRESHOLD = 20.0
SUCCESS_ANGLE_THRESHOLD = math.pi / 9

PUSHERS = ("force_limited", "kinematic")
#: Force cap of the force-limited pusher (mass x px/s^2; pusher and block have mass 1): full-speed
#: pushes (action 100) of a free block move it as the kinematic pusher does (within ~1 px; 3e4 would
#: halve their speed), while a block jammed against a wall stops the pusher.
PUSHER_MAX_FORCE = 1.0e5
#: Physics substeps per PD update of the force-limited pusher, and the share of a contact's overlap
#: corrected per substep (pymunk's default: ~6 % per 1/100 s). With one substep and the default, a block
#: hitting a wall at speed still overlapped it by up to 3 px at the next frame; with these, by < 1.1 px.
PUSHER_SUBSTEPS = 2
CONTACT_CORRECTION = 0.5


def _to_world(points: np.ndarray, x: float, y: float, angle: float) -> np.ndarray:
    """Local (N, 2) points of a body at pose (x, y, angle) -> world (N, 2) points."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return points @ rot.T + np.array([x, y])


def _inside(poly: np.ndarray, point: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether ``point`` (2,) is in the convex counter-clockwise polygon ``poly`` (V, 2), boundary included."""
    edges = np.roll(poly, -1, axis=0) - poly
    rel = point - poly
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -tol))


def _split_points(a, b, c, e) -> list[float]:
    """Parameters t in [0, 1] of segment a->b where segment c->e crosses or touches it."""
    d, f = b - a, e - c
    denom = d[0] * f[1] - d[1] * f[0]
    if abs(denom) < 1e-12:  # parallel: the projections of c and e if the lines coincide
        if abs(d[0] * (c - a)[1] - d[1] * (c - a)[0]) > 1e-9:
            return []
        return [float((p - a) @ d / (d @ d)) for p in (c, e)]
    t = ((c - a)[0] * f[1] - (c - a)[1] * f[0]) / denom
    u = ((c - a)[0] * d[1] - (c - a)[1] * d[0]) / denom
    return [float(t)] if 0.0 <= u <= 1.0 else []


class BlockShape:
    """A rigid block made of convex polygons (local frame, y down, canvas pixels); its pose is its origin.

    Args:
        name: the shape's name.
        parts: convex polygons (any vertex order), each a sequence of (x, y); they may touch, not overlap.
        symmetry: order of the shape's rotational symmetry about its origin (1: none, 2: Z and I, 4: square
            and plus): poses whose angles differ by a multiple of ``2 pi / symmetry`` look the same.
        moment: moment of inertia at mass 1; ``None``: the uniform shape's, about ``center_of_gravity``.
        center_of_gravity: in the local frame; ``None``: the area centroid.

    Derived: ``outline_starts``/``outline_ends``/``outline_normals`` (E, 2), the boundary of the union
    of the parts as segments with their outward normals; ``centroid`` (2,); ``area``.

    Examples:
        >>> square = BlockShape("square", [[(-40, -40), (40, -40), (40, 40), (-40, 40)]], symmetry=4)
        >>> len(square.outline_starts), square.area, square.centroid.tolist()
        (4, 6400.0, [0.0, 0.0])
        >>> len(T_SHAPE.outline_starts), round(T_SHAPE.distance(np.array([0.0, -10.0]), 0.0, 0.0, 0.0), 6)
        (8, 10.0)
    """

    def __init__(self, name: str, parts, symmetry: int = 1, moment: float | None = None,
                 center_of_gravity=None):
        if int(symmetry) < 1:
            raise ValueError(f"BlockShape symmetry must be >= 1, got {symmetry!r}")
        self.name, self.symmetry = str(name), int(symmetry)
        self.parts = tuple(self._counter_clockwise(np.asarray(p, dtype=np.float64)) for p in parts)  # (V, 2) each
        areas, centres = zip(*(self._area_centroid(p) for p in self.parts))
        self.area = float(sum(areas))
        self.centroid = sum(a * c for a, c in zip(areas, centres)) / self.area
        if center_of_gravity is None:
            center_of_gravity = self.centroid
        self.center_of_gravity = np.asarray(center_of_gravity, dtype=np.float64)
        if moment is None:
            offset = tuple(-self.center_of_gravity)
            moment = sum(pymunk.moment_for_poly(a / self.area, [tuple(v) for v in p], offset)
                         for a, p in zip(areas, self.parts))
        self.moment = float(moment)
        self.outline_starts, self.outline_ends, self.outline_normals = self._outline()

    @staticmethod
    def _counter_clockwise(poly: np.ndarray) -> np.ndarray:
        centre = poly.mean(0)
        return poly[np.argsort(np.arctan2(poly[:, 1] - centre[1], poly[:, 0] - centre[0]))]

    @staticmethod
    def _area_centroid(poly: np.ndarray) -> tuple[float, np.ndarray]:
        x, y, xn, yn = poly[:, 0], poly[:, 1], np.roll(poly[:, 0], -1), np.roll(poly[:, 1], -1)
        cross = x * yn - xn * y  # (V,) shoelace terms
        area = 0.5 * cross.sum()
        return float(area), np.array([(x + xn) @ cross, (y + yn) @ cross]) / (6.0 * area)

    def _outline(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every part's edges, split where other parts touch them, less the pieces inside the union."""
        pieces = []
        for i, poly in enumerate(self.parts):
            others = [p for j, p in enumerate(self.parts) if j != i]
            for a, b in zip(poly, np.roll(poly, -1, axis=0)):
                d = b - a
                normal = np.array([d[1], -d[0]]) / np.linalg.norm(d)  # outward for counter-clockwise parts
                ts = {0.0, 1.0}
                for other in others:
                    for c, e in zip(other, np.roll(other, -1, axis=0)):
                        ts.update(t for t in _split_points(a, b, c, e) if 0.0 < t < 1.0)
                ts = sorted(ts)
                for t0, t1 in zip(ts[:-1], ts[1:]):
                    probe = a + 0.5 * (t0 + t1) * d + 1e-6 * normal  # just outside this piece
                    if t1 - t0 > 1e-9 and not any(_inside(other, probe) for other in others):
                        pieces.append((a + t0 * d, a + t1 * d, normal))
        return tuple(np.array([p[k] for p in pieces]) for k in range(3))

    def world_parts(self, x: float, y: float, angle: float) -> list[np.ndarray]:
        """The parts' vertices (V, 2) in world coordinates at pose (x, y, angle)."""
        return [_to_world(p, x, y, angle) for p in self.parts]

    def distance(self, point: np.ndarray, x: float, y: float, angle: float) -> float:
        """Distance from a world point (2,) to the block at pose (x, y, angle); 0 inside."""
        c, s = math.cos(angle), math.sin(angle)
        dx, dy = np.asarray(point, dtype=np.float64) - (x, y)
        local = np.array([c * dx + s * dy, -s * dx + c * dy])
        if any(_inside(p, local) for p in self.parts):
            return 0.0
        a, b = self.outline_starts, self.outline_ends
        t = np.clip(np.sum((local - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0.0, 1.0)
        return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - local, axis=1)))

    def wall_overlap(self, x: float, y: float, angle: float) -> float:
        """How far (px) the block at pose (x, y, angle) reaches past the walls' inner faces; 0 if inside."""
        points = np.concatenate(self.world_parts(x, y, angle))
        return float(np.maximum(0.0, np.maximum(WALL_INNER_LO - points, points - WALL_INNER_HI)).max())

    def add_to(self, space: pymunk.Space, mass: float, friction: float) -> pymunk.Body:
        """Add the block to ``space`` as a dynamic body with one pymunk polygon per part (the one place
        shapes are built); returns the body, its origin at (0, 0)."""
        body = pymunk.Body(mass, mass * self.moment)
        polys = [pymunk.Poly(body, [tuple(v) for v in p]) for p in self.parts]
        for poly in polys:
            poly.friction = friction  # pymunk reads friction from shapes, never from bodies
        body.center_of_gravity = tuple(self.center_of_gravity)
        space.add(body, *polys)
        return body


#: PushT's T. The reference sums the bar's moment (about the origin) twice and puts the centre of
#: gravity halfway between the parts' centres; both kept for identical dynamics.
T_SHAPE = BlockShape("T", (T_BAR, T_STEM), moment=2 * pymunk.moment_for_poly(1.0, T_BAR), center_of_gravity=(0, 45))


def pose_distances(goal_state, state, symmetry=1) -> tuple[np.ndarray, np.ndarray]:
    """PushT's ``(pos_dist, angle_dist)`` between states (..., >= 5): the norm of the (agent_xy, block_xy)
    difference and the block-angle difference wrapped to [0, pi / symmetry] (``symmetry`` may be an array)."""
    g, s = to_numpy(goal_state), to_numpy(state)
    pos_dist = np.linalg.norm(g[..., :4] - s[..., :4], axis=-1)
    n = np.asarray(symmetry, dtype=np.float64)
    return pos_dist, np.abs(wrap_angle(n * (g[..., 4] - s[..., 4]))) / n


def score_pusht(goal_state, state) -> dict:
    """The paper's PushT success test between two states (7,) or batches (..., 7).

    ``pos_dist`` is the norm of the 4-vector (agent_xy, block_xy) difference, ``angle_dist`` the
    wrapped block-angle difference in [0, pi]; success needs ``pos_dist < 20`` and
    ``angle_dist < pi / 9``. Batched inputs give arrays of shape ``(...)``.

    Examples:
        >>> g = np.array([100, 100, 250, 250, 0.05, 0, 0])
        >>> s = np.array([110, 100, 250, 250, 2 * np.pi - 0.05, 0, 0])
        >>> score_pusht(g, s)["success"]
        True
    """
    pos_dist, angle_dist = pose_distances(goal_state, state)
    success = (pos_dist < SUCCESS_POS_THRESHOLD) & (angle_dist < SUCCESS_ANGLE_THRESHOLD)
    return goal_verdict(success, pos_dist=pos_dist, angle_dist=angle_dist)


def _undamped_velocity(body, gravity, damping, dt):
    """pymunk velocity update ignoring the space's damping (which zeroes the block's velocity each step)."""
    pymunk.Body.update_velocity(body, gravity, 1.0, dt)


class PushTEnv(GoalEnv):
    """PushT with DINO-WM's semantics as a :class:`~dinowm_rl.envs.base.GoalEnv` (``batch_size=[]``, cpu).

    State (7,): ``[agent_x, agent_y, block_x, block_y, block_angle, agent_vx, agent_vy]`` in pixels of
    the 512 canvas (angle in radians, not wrapped, so that ``set_state``/``get_state`` round-trip).
    Proprio (4,): ``[agent_x, agent_y, agent_vx, agent_vy]``. Action (2,): a displacement of the PD
    target from the pusher's current position, clipped to ``[-action_max, action_max]``.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each action coordinate, in canvas pixels. DINO-WM multiplies its unit
            actions by ``action_scale=100`` px (and does not clip); 100 px keeps that scale. With
            the PD gains a constant action ``a`` moves the pusher ~``a / 2`` px per step at steady
            state, so 100 covers fast expert-like motion.
        friction: Coulomb friction of the block's and the pusher's shapes; pymunk multiplies the two,
            so pusher-block contacts get ``friction ** 2``, and walls stay frictionless. 1 is what the
            reference means (``body.friction = 1``); 0 is what it simulates (pymunk ignores bodies' friction).
        pusher: ``"force_limited"`` (a dynamic disc dragged towards the PD motion by a joint whose force
            is capped at :data:`PUSHER_MAX_FORCE`) or ``"kinematic"`` (the reference's infinitely strong
            pusher, which squeezes blocks into walls; with ``friction=0`` the earlier physics exactly).
        keep_agent_inside: clip the PD target to the walled area (a kinematic pusher ignores walls,
            and a pusher that leaves the image is a state no frame shows).
        supersample: draw at this multiple of ``render_size`` and downsample (antialiasing).
        explorer_noise: the data explorer's per-step action noise: each segment draws its std
            uniformly in ``[0, explorer_noise] x action_max`` (:class:`PushTExplorer`). Larger
            values give jerkier data, nearer the independent per-step draws of a CEM planner.

    Examples:
        >>> env = PushTEnv(render_size=64, seed=0)
        >>> env.action_dim, env.proprio_dim, env.state_dim
        (2, 4, 7)
        >>> td = env.reset()
        >>> td["pixels"].shape, td["proprio"].shape, td["state"].shape
        (torch.Size([64, 64, 3]), torch.Size([4]), torch.Size([7]))
        >>> td = env.rand_step(td)
        >>> td["next", "pixels"].dtype
        torch.uint8
    """

    sim_hz = 100
    control_hz = 10
    # PD gains of diffusion-policy's PushT: critically damped (kv = 2 sqrt(kp)), 0.1 s time constant.
    k_p = 100.0
    k_v = 20.0
    block_mass = 1.0
    agent_mass = 1.0  # of the force-limited pusher
    _n_state = 7  # state entries; subclasses append theirs

    def __init__(
        self,
        render_size: int = 224,
        seed: int | None = None,
        action_max: float = 100.0,
        friction: float = 1.0,
        pusher: str = "force_limited",
        keep_agent_inside: bool = True,
        supersample: int = 2,
        explorer_noise: float = 0.1,
        **kwargs,
    ):
        if int(supersample) < 1:
            raise ValueError(f"env.supersample must be >= 1, got {supersample!r}")
        if not float(friction) >= 0:
            raise ValueError(f"env.friction must be >= 0, got {friction!r}")
        if not float(explorer_noise) >= 0:
            raise ValueError(f"env.explorer_noise must be >= 0, got {explorer_noise!r}")
        if pusher not in PUSHERS:
            raise ValueError(f"env.pusher must be one of {PUSHERS}, got {pusher!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.friction = float(friction)
        self.pusher = pusher
        self.keep_agent_inside = bool(keep_agent_inside)
        self.supersample = int(supersample)
        self.explorer_noise = float(explorer_noise)
        self._draw_size = self.render_size * self.supersample
        self._px = self._draw_size / WORLD_SIZE
        self._backgrounds: dict[str, Image.Image] = {}  # per block shape: walls and the green copy
        self._shape = T_SHAPE
        self._finish_init(action_dim=2, proprio_dim=4, state_dim=self._n_state)

    # ------------------------------------------------------------------ physics
    def block_shape_of(self, state: np.ndarray) -> BlockShape:
        """The block of a state: PushT's is always the T."""
        return T_SHAPE

    def _build_space(self) -> None:
        """(Re)create the pymunk world; a fresh space has no contact cache, which makes
        ``set_state`` + identical actions reproduce identical trajectories."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        # pymunk's damping is the fraction of velocity *kept* per second: 0 zeroes the block's
        # velocity each substep, so it moves only while pushed (quasi-static, as in the reference).
        space.damping = 0.0
        # The reference's walls are 2 px-radius segments, through which a squeezed block tunnels out of
        # view; 100 px thick slabs whose inner faces coincide with the drawn walls keep it on the canvas.
        lo, hi, t = WALL_INNER_LO, WALL_INNER_HI, 100.0
        for x0, y0, x1, y1 in ((lo - t, lo - t, lo, hi + t), (hi, lo - t, hi + t, hi + t),
                               (lo - t, lo - t, hi + t, lo), (lo - t, hi, hi + t, hi + t)):
            space.add(pymunk.Poly(space.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))

        self._control = None
        if self.pusher == "kinematic":
            agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        else:
            # A disc that cannot turn and keeps its velocity between steps; a joint with no position
            # correction (max_bias 0) matches its velocity to a kinematic control body's, with a capped
            # force: a block jammed against a wall stops the pusher instead of entering the wall.
            agent = pymunk.Body(self.agent_mass, math.inf)
            agent.velocity_func = _undamped_velocity
            self._control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            joint = pymunk.PivotJoint(self._control, agent, (0.0, 0.0), (0.0, 0.0))
            joint.max_bias, joint.max_force = 0.0, PUSHER_MAX_FORCE
            space.add(self._control, joint)
            space.collision_bias = (1.0 - CONTACT_CORRECTION) ** (self.sim_hz * PUSHER_SUBSTEPS)
        agent_shape = pymunk.Circle(agent, AGENT_RADIUS)
        agent_shape.friction = self.friction
        space.add(agent, agent_shape)
        block = self._shape.add_to(space, self.block_mass, self.friction)
        self._space, self._agent, self._block = space, agent, block

    def get_state(self) -> np.ndarray:
        """The 7-d state ``[agent_xy, block_xy, block_angle, agent_vxy]``, float32 (7,).

        Examples:
            >>> env = PushTEnv(render_size=32, seed=0)
            >>> s = np.array([100, 200, 300, 250, 0.5, 1.0, -2.0], dtype=np.float32)
            >>> env.set_state(s)
            >>> bool(np.allclose(env.get_state(), s, atol=1e-6))
            True
        """
        a, b = self._agent, self._block
        return np.array(
            [a.position.x, a.position.y, b.position.x, b.position.y, b.angle, a.velocity.x, a.velocity.y],
            dtype=np.float32,
        )

    def set_state(self, state) -> None:
        """Place pusher and block exactly at ``state`` (7,), block at rest, in a fresh space."""
        s = self._state_array(state)
        self._shape = self.block_shape_of(s)
        self._build_space()
        self._agent.position = (float(s[0]), float(s[1]))
        self._agent.velocity = (float(s[5]), float(s[6]))
        # pymunk rotates about the centre of gravity, which moves the origin: set the angle first
        # so that the origin lands exactly on (block_x, block_y).
        self._block.angle = float(s[4])
        self._block.position = (float(s[2]), float(s[3]))
        self._block.velocity = (0.0, 0.0)
        self._block.angular_velocity = 0.0
        self._space.reindex_shapes_for_body(self._agent)
        self._space.reindex_shapes_for_body(self._block)

    def _sample_pose(self, rng: np.random.Generator, shape: BlockShape) -> np.ndarray:
        """PushT's 7 state entries as gym-pusht draws them, redrawn while the pusher touches the block or
        the block reaches into a wall (~5 % of the T's draws would)."""
        while True:
            agent = rng.uniform(50.0, 450.0, size=2)
            block = rng.uniform(100.0, 400.0, size=2)
            angle = rng.uniform(-np.pi, np.pi)
            if shape.distance(agent, *block, angle) > AGENT_RADIUS + 2.0 and shape.wall_overlap(*block, angle) == 0:
                return np.array([*agent, *block, angle, 0.0, 0.0], dtype=np.float32)

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A random start (7,): :meth:`_sample_pose` of the T.

        Examples:
            >>> PushTEnv(render_size=16).sample_state(np.random.default_rng(0)).shape
            (7,)
        """
        return self._sample_pose(rng, T_SHAPE)

    def wall_overlap(self, state) -> float:
        """How far (px) the block of ``state`` reaches past the walls' inner faces (0 when it does not)."""
        s = to_numpy(state)
        return self.block_shape_of(s).wall_overlap(float(s[2]), float(s[3]), float(s[4]))

    def _apply_action(self, action: np.ndarray) -> None:
        target = np.array([self._agent.position.x, self._agent.position.y]) + action
        if self.keep_agent_inside:
            target = np.clip(target, 5.0 + AGENT_RADIUS, 506.0 - AGENT_RADIUS)
        tx, ty = float(target[0]), float(target[1])
        dt = 1.0 / self.sim_hz
        for _ in range(self.sim_hz // self.control_hz):
            p, v = self._agent.position, self._agent.velocity
            ax = self.k_p * (tx - p.x) - self.k_v * v.x
            ay = self.k_p * (ty - p.y) - self.k_v * v.y
            velocity = (v.x + ax * dt, v.y + ay * dt)
            if self._control is None:  # kinematic: the pusher moves as commanded, whatever is in the way
                self._agent.velocity = velocity
                self._space.step(dt)
                continue
            for _ in range(PUSHER_SUBSTEPS):
                self._control.position = self._agent.position
                self._control.velocity = velocity
                self._space.step(dt / PUSHER_SUBSTEPS)

    # ---------------------------------------------------------------- rendering
    def _world_to_px(self, points) -> list[tuple[float, float]]:
        # pixel centres sit at half-integers: a world point x maps to x * px - 0.5
        k = self._px
        return [(x * k - 0.5, y * k - 0.5) for x, y in points]

    def _background(self) -> Image.Image:
        """Walls and the green copy of the current block at :data:`GOAL_POSE`, drawn once per shape."""
        shape = self._shape
        if shape.name not in self._backgrounds:
            img = Image.new("RGB", (self._draw_size, self._draw_size), COLOR_BACKGROUND)
            draw = ImageDraw.Draw(img)
            width = max(1, round(2 * WALL_RADIUS * self._px))
            for a, b in WALL_SEGMENTS:
                draw.line(self._world_to_px([a, b]), fill=COLOR_WALL, width=width)
            for part in shape.world_parts(*GOAL_POSE):
                draw.polygon(self._world_to_px(part), fill=COLOR_GOAL)
            self._backgrounds[shape.name] = img
        return self._backgrounds[shape.name]

    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3).

        Examples:
            >>> PushTEnv(render_size=48, seed=0).render().shape
            (48, 48, 3)
        """
        img = self._background().copy()
        draw = ImageDraw.Draw(img)
        b = self._block
        for part in self._shape.world_parts(b.position.x, b.position.y, b.angle):
            draw.polygon(self._world_to_px(part), fill=COLOR_BLOCK)
        ax, ay = self._agent.position
        (cx, cy), r = self._world_to_px([(ax, ay)])[0], AGENT_RADIUS * self._px
        draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=COLOR_AGENT)
        if self.supersample > 1:
            # box-filter downsampling by an integer factor; PIL's reduce is ~4x faster than resize
            img = img.reduce(self.supersample)
        return np.asarray(img, dtype=np.uint8)

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        return state[[0, 1, 5, 6]]  # agent xy and velocity (4,)

    # -------------------------------------------------------------- evaluation
    def score(self, goal_state, state) -> dict:
        """:func:`score_pusht`; ``success`` plus ``pos_dist`` and ``angle_dist``.

        Examples:
            >>> env = PushTEnv(render_size=16)
            >>> env.score(env.get_state(), env.get_state())
            {'success': True, 'pos_dist': 0.0, 'angle_dist': 0.0}
        """
        return score_pusht(goal_state, state)

    def success_thresholds(self) -> dict[str, float]:
        return {"pos_dist": SUCCESS_POS_THRESHOLD, "angle_dist": SUCCESS_ANGLE_THRESHOLD}

    def object_moved(self, first_state, last_state, min_shift: float = 10.0, min_turn: float = 0.2) -> bool:
        """Whether the block moved (> ``min_shift`` px) or turned (> ``min_turn`` rad): data quality.

        Examples:
            >>> PushTEnv(render_size=16).object_moved(np.zeros(7), np.array([0, 0, 12, 0, 0, 0, 0]))
            True
        """
        a, b = to_numpy(first_state), to_numpy(last_state)
        shift = np.linalg.norm(a[2:4] - b[2:4])
        return bool(shift > min_shift or abs(wrap_angle(a[4] - b[4])) > min_turn)

    # ---------------------------------------------------------------- explorer
    def make_explorer(self, seed: int) -> StatePolicy:
        """A scripted, noisy pushing policy (:class:`PushTExplorer`) for one trajectory.

        Examples:
            >>> env = PushTEnv(render_size=32, seed=0)
            >>> rollout = env.rollout(10, env.make_explorer(seed=0))
            >>> a = rollout["action"]
            >>> a.shape, bool((a.abs() <= env.action_max).all())
            (torch.Size([10, 2]), True)
        """
        return StatePolicy(PushTExplorer(np.random.default_rng(seed), self.action_max, block_shape=self.block_shape_of,
                                         max_noise=self.explorer_noise))


class PushTExplorer:
    """Waypoint-following pusher: mostly "approach a contact point just outside the block, then push
    through it in a random direction", sometimes a free-space waypoint; speeds, noise levels and
    segment lengths are redrawn per segment so that the action distribution stays broad.

    A callable ``explorer(state) -> action (2,)`` float32 on PushT-layout states (block pose in
    entries 2:5); :meth:`PushTEnv.make_explorer` wraps it as a TensorDict policy.

    Args:
        rng: the trajectory's generator (all randomness comes from it).
        action_max: the env's action bound, in canvas pixels.
        free_prob: probability that a new segment is a free-space move instead of a push.
        block_shape: the block (:class:`BlockShape`), or a callable ``state -> BlockShape``.
        max_noise: each segment's action noise std is drawn in ``[0, max_noise] x action_max``.

    Examples:
        >>> import torch
        >>> env = PushTEnv(render_size=32, seed=1)
        >>> explorer = PushTExplorer(np.random.default_rng(1), env.action_max)
        >>> td = env.reset()
        >>> for _ in range(5):
        ...     td = env.step(td.set("action", torch.as_tensor(explorer(env.get_state()))))["next"]
    """

    def __init__(self, rng: np.random.Generator, action_max: float, free_prob: float = 0.2,
                 block_shape: BlockShape | Callable[[np.ndarray], BlockShape] = T_SHAPE, max_noise: float = 0.1):
        self.rng = rng
        self.action_max = float(action_max)
        self.free_prob, self.max_noise = free_prob, max_noise
        self._shape_of = block_shape if callable(block_shape) else (lambda state: block_shape)
        self._phase = "none"
        self._steps_left = 0
        # a contact point and outward normal (block frame, each (2,)), or a fixed world waypoint (2,)
        self._contact_local = np.zeros(2)
        self._normal_local = np.zeros(2)
        self._standoff = 0.0
        self._waypoint = np.zeros(2)
        self._speed = 0.0
        self._noise = 0.0

    def _new_segment(self, state: np.ndarray, action_max: float) -> None:
        rng = self.rng
        # Moderate speeds (the pusher covers ~a/2 px per step): at 25 env steps the goal is then
        # typically 100-200 px away, as with the paper's replayed demonstrations, not across the table.
        self._speed = rng.uniform(0.05, 0.4) * action_max
        self._noise = rng.uniform(0.0, self.max_noise) * action_max
        if rng.random() < self.free_prob:
            self._phase = "free"
            self._waypoint = rng.uniform(40.0, WORLD_SIZE - 40.0, size=2)
            self._steps_left = int(rng.integers(3, 15))
            return
        # contact point uniform along the block's outline (segment chosen by length)
        shape = self._shape_of(state)
        starts, edges = shape.outline_starts, shape.outline_ends - shape.outline_starts
        lengths = np.linalg.norm(edges, axis=1)
        bx, by, ba = float(state[2]), float(state[3]), float(state[4])
        centroid = _to_world(shape.centroid[None], bx, by, ba)[0]
        to_centre = WORLD_SIZE / 2 - centroid
        near_wall = min(centroid.min(), WORLD_SIZE - centroid.max()) < 150.0
        for _ in range(8):
            i = rng.choice(len(edges), p=lengths / lengths.sum())
            push_dir = -_to_world(shape.outline_normals[i][None], 0.0, 0.0, ba)[0]
            # near a wall, mostly refuse pushes towards it: blocks jammed against walls teach
            # the model little
            if not near_wall or push_dir @ to_centre > 0 or rng.random() < 0.2:
                break
        self._contact_local = starts[i] + rng.uniform(0.05, 0.95) * edges[i]
        self._normal_local = shape.outline_normals[i]
        self._standoff = AGENT_RADIUS + rng.uniform(4.0, 20.0)
        self._phase = "approach"
        self._steps_left = int(rng.integers(6, 20))

    def _start_push(self, state: np.ndarray) -> None:
        rng = self.rng
        bx, by, ba = float(state[2]), float(state[3]), float(state[4])
        contact = _to_world(self._contact_local[None], bx, by, ba)[0]
        normal = _to_world(self._normal_local[None], 0.0, 0.0, ba)[0]
        # push roughly into the block, with a random slant so that it also turns
        slant = rng.uniform(-0.7, 0.7)
        c, s = math.cos(slant), math.sin(slant)
        direction = -np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]])
        start = contact + normal * AGENT_RADIUS
        # stop pushes short of the walls, where the block would be jammed
        self._waypoint = np.clip(start + direction * rng.uniform(25.0, 90.0), 50.0, WORLD_SIZE - 50.0)
        self._phase = "push"
        self._steps_left = int(rng.integers(3, 12))

    def __call__(self, state: np.ndarray) -> np.ndarray:
        agent = state[:2].astype(np.float64)
        action_max = self.action_max
        if self._phase == "none" or self._steps_left <= 0:
            self._new_segment(state, action_max)
        if self._phase == "approach":
            bx, by, ba = float(state[2]), float(state[3]), float(state[4])
            # re-anchored every step: the block may have moved under an earlier push
            local = self._contact_local + self._normal_local * self._standoff
            self._waypoint = _to_world(local[None], bx, by, ba)[0]
            if np.linalg.norm(self._waypoint - agent) < 8.0:
                self._start_push(state)
        elif np.linalg.norm(self._waypoint - agent) < 8.0:
            self._new_segment(state, action_max)
            return self(state)
        self._steps_left -= 1

        delta = self._waypoint - agent
        dist = float(np.linalg.norm(delta))
        step = delta if dist <= self._speed else delta * (self._speed / dist)
        action = step + self.rng.normal(0.0, self._noise + 1e-6, size=2)
        return np.clip(action, -action_max, action_max).astype(np.float32)
