"""PushT: push a T-shaped block with a round pusher, as DINO-WM's reference builds it.

Physics (pymunk, own code) follow the diffusion-policy / DINO-WM PushT: a 512 x 512 canvas with walls,
a kinematic round pusher driven by a PD controller, a dynamic T block, no gravity, 100 Hz simulation
under 10 Hz control. Actions are *relative*: each step commands ``target = agent_xy + action``.

The T block's pose is the pose of its body origin, the middle of the top edge of its bar (the
reference's convention), and the fixed green T at (256, 256, pi/4) is only drawn, never collided with.
"""
from __future__ import annotations

import math

import numpy as np
import pymunk
import torch  # noqa: F401  (the doctests use it)
from PIL import Image, ImageDraw

from dinowm_rl.envs.base import GoalEnv, StatePolicy, goal_verdict, to_numpy

#: Side of the simulation canvas, in pixels; every state coordinate is in these units.
WORLD_SIZE = 512.0
AGENT_RADIUS = 15.0
#: T geometry in the block's local frame (y down): a 120 x 30 bar whose top edge is the body
#: origin, over a 30 x 90 stem; the standard PushT T (``scale=30``, ``length=4``).
T_BAR = ((-60.0, 0.0), (60.0, 0.0), (60.0, 30.0), (-60.0, 30.0))
T_STEM = ((-15.0, 30.0), (15.0, 30.0), (15.0, 120.0), (-15.0, 120.0))
#: Outline of the union, clockwise on screen, with each edge's outward normal; the explorer picks
#: its contact points on it.
T_OUTLINE = np.array(
    [(-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30)],
    dtype=np.float64,
)
T_OUTLINE_NORMALS = np.array(
    [(0, -1), (1, 0), (0, 1), (1, 0), (0, 1), (-1, 0), (0, 1), (-1, 0)], dtype=np.float64
)
GOAL_POSE = (256.0, 256.0, math.pi / 4)
WALL_SEGMENTS = (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))
WALL_RADIUS = 2.0

COLOR_BACKGROUND = (255, 255, 255)
COLOR_WALL = (211, 211, 211)  # LightGray
COLOR_GOAL = (144, 238, 144)  # LightGreen
COLOR_BLOCK = (119, 136, 153)  # LightSlateGray
COLOR_AGENT = (65, 105, 225)  # RoyalBlue

#: Success thresholds of the paper (state space, pixels of the 512 canvas / radians).
SUCCESS_POS_THRESHOLD = 20.0
SUCCESS_ANGLE_THRESHOLD = math.pi / 9


def wrap_angle(angle):
    """Map angles to [-pi, pi).

    Examples:
        >>> round(float(wrap_angle(2 * np.pi - 0.05)), 6)
        -0.05
    """
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def _to_world(points: np.ndarray, x: float, y: float, angle: float) -> np.ndarray:
    """Local (N, 2) points of a body at pose (x, y, angle) -> world (N, 2) points."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return points @ rot.T + np.array([x, y])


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
    g, s = to_numpy(goal_state), to_numpy(state)
    pos_dist = np.linalg.norm(g[..., :4] - s[..., :4], axis=-1)
    angle_dist = np.abs(wrap_angle(g[..., 4] - s[..., 4]))
    success = (pos_dist < SUCCESS_POS_THRESHOLD) & (angle_dist < SUCCESS_ANGLE_THRESHOLD)
    return goal_verdict(success, pos_dist=pos_dist, angle_dist=angle_dist)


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
        friction: Coulomb friction of the block and pusher shapes. The reference sets
            ``body.friction``, which pymunk ignores, so its contacts are frictionless: 0 by default.
        keep_agent_inside: clip the PD target to the walled area; the kinematic pusher ignores
            walls, and a pusher that leaves the image is a state no frame shows.
        supersample: draw at this multiple of ``render_size`` and downsample (antialiasing).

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

    def __init__(
        self,
        render_size: int = 224,
        seed: int | None = None,
        action_max: float = 100.0,
        friction: float = 0.0,
        keep_agent_inside: bool = True,
        supersample: int = 2,
        **kwargs,
    ):
        if int(supersample) < 1:
            raise ValueError(f"env.supersample must be >= 1, got {supersample!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.friction = float(friction)
        self.keep_agent_inside = bool(keep_agent_inside)
        self.supersample = int(supersample)
        self._draw_size = self.render_size * self.supersample
        self._px = self._draw_size / WORLD_SIZE
        self._background = self._make_background()
        self._finish_init(action_dim=2, proprio_dim=4, state_dim=7)

    # ------------------------------------------------------------------ physics
    def _build_space(self) -> None:
        """(Re)create the pymunk world; a fresh space has no contact cache, which makes
        ``set_state`` + identical actions reproduce identical trajectories."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        # pymunk's damping is the fraction of velocity *kept* per second: 0 zeroes the block's
        # velocity each substep, so it moves only while pushed (quasi-static, as in the reference).
        space.damping = 0.0
        # The reference's walls are 2 px-radius segments, through which a block squeezed by the
        # (infinitely strong) kinematic pusher tunnels out of view; colliding with 100 px thick
        # slabs whose inner faces coincide with the drawn walls keeps it on the canvas.
        lo, hi, t = 5.0 + WALL_RADIUS, 506.0 - WALL_RADIUS, 100.0
        for x0, y0, x1, y1 in ((lo - t, lo - t, lo, hi + t), (hi, lo - t, hi + t, hi + t),
                               (lo - t, lo - t, hi + t, lo), (lo - t, hi, hi + t, hi + t)):
            space.add(pymunk.Poly(space.static_body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))

        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        agent_shape = pymunk.Circle(agent, AGENT_RADIUS)
        agent_shape.friction = self.friction
        space.add(agent, agent_shape)

        # The reference sums the bar's moment (about the origin) twice; kept for identical dynamics.
        inertia = 2 * pymunk.moment_for_poly(self.block_mass, T_BAR)
        block = pymunk.Body(self.block_mass, inertia)
        bar, stem = pymunk.Poly(block, T_BAR), pymunk.Poly(block, T_STEM)
        for shape in (bar, stem):
            shape.friction = self.friction
        block.center_of_gravity = (bar.center_of_gravity + stem.center_of_gravity) / 2
        space.add(block, bar, stem)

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

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A random start (7,) as gym-pusht draws it, resampled while the pusher overlaps the block.

        Examples:
            >>> PushTEnv(render_size=16).sample_state(np.random.default_rng(0)).shape
            (7,)
        """
        while True:
            agent = rng.uniform(50.0, 450.0, size=2)
            block = rng.uniform(100.0, 400.0, size=2)
            angle = rng.uniform(-np.pi, np.pi)
            if _t_distance(agent, block, angle) > AGENT_RADIUS + 2.0:
                return np.array([*agent, *block, angle, 0.0, 0.0], dtype=np.float32)

    def _apply_action(self, action: np.ndarray) -> None:
        target = np.array([self._agent.position.x, self._agent.position.y]) + action
        if self.keep_agent_inside:
            lo, hi = 5.0 + AGENT_RADIUS, 506.0 - AGENT_RADIUS
            target = np.clip(target, lo, hi)
        tx, ty = float(target[0]), float(target[1])
        dt = 1.0 / self.sim_hz
        for _ in range(self.sim_hz // self.control_hz):
            p, v = self._agent.position, self._agent.velocity
            ax = self.k_p * (tx - p.x) - self.k_v * v.x
            ay = self.k_p * (ty - p.y) - self.k_v * v.y
            self._agent.velocity = (v.x + ax * dt, v.y + ay * dt)
            self._space.step(dt)

    # ---------------------------------------------------------------- rendering
    def _world_to_px(self, points) -> list[tuple[float, float]]:
        # pixel centres sit at half-integers: a world point x maps to x * px - 0.5
        k = self._px
        return [(x * k - 0.5, y * k - 0.5) for x, y in points]

    def _make_background(self) -> Image.Image:
        img = Image.new("RGB", (self._draw_size, self._draw_size), COLOR_BACKGROUND)
        draw = ImageDraw.Draw(img)
        width = max(1, round(2 * WALL_RADIUS * self._px))
        for a, b in WALL_SEGMENTS:
            draw.line(self._world_to_px([a, b]), fill=COLOR_WALL, width=width)
        gx, gy, ga = GOAL_POSE
        for box in (T_BAR, T_STEM):
            draw.polygon(self._world_to_px(_to_world(np.array(box), gx, gy, ga)), fill=COLOR_GOAL)
        return img

    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3).

        Examples:
            >>> PushTEnv(render_size=48, seed=0).render().shape
            (48, 48, 3)
        """
        img = self._background.copy()
        draw = ImageDraw.Draw(img)
        b = self._block
        bx, by, ba = b.position.x, b.position.y, b.angle
        for box in (T_BAR, T_STEM):
            draw.polygon(self._world_to_px(_to_world(np.array(box), bx, by, ba)), fill=COLOR_BLOCK)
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
        return StatePolicy(PushTExplorer(np.random.default_rng(seed), self.action_max))


def _t_distance(point: np.ndarray, block_xy: np.ndarray, angle: float) -> float:
    """Distance from a world point to the T block (0 inside), via the block's local frame."""
    c, s = math.cos(angle), math.sin(angle)
    d = np.asarray(point, dtype=np.float64) - np.asarray(block_xy, dtype=np.float64)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    dist = np.inf
    for box in (T_BAR, T_STEM):
        lo, hi = np.array(box[0]), np.array(box[2])
        gap = np.maximum(np.maximum(lo - local, local - hi), 0.0)
        dist = min(dist, float(np.linalg.norm(gap)))
    return dist


class PushTExplorer:
    """Waypoint-following pusher: mostly "approach a contact point just outside the T, then push
    through it in a random direction", sometimes a free-space waypoint; speeds, noise levels and
    segment lengths are redrawn per segment so that the action distribution stays broad.

    A callable ``explorer(state (7,)) -> action (2,)`` float32; :meth:`PushTEnv.make_explorer` wraps
    it as a TensorDict policy.

    Args:
        rng: the trajectory's generator (all randomness comes from it).
        action_max: the env's action bound, in canvas pixels.
        free_prob: probability that a new segment is a free-space move instead of a push.

    Examples:
        >>> env = PushTEnv(render_size=32, seed=1)
        >>> explorer = PushTExplorer(np.random.default_rng(1), env.action_max)
        >>> td = env.reset()
        >>> for _ in range(5):
        ...     td = env.step(td.set("action", torch.as_tensor(explorer(env.get_state()))))["next"]
    """

    def __init__(self, rng: np.random.Generator, action_max: float, free_prob: float = 0.2):
        self.rng = rng
        self.action_max = float(action_max)
        self.free_prob = free_prob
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
        self._noise = rng.uniform(0.0, 0.1) * action_max
        if rng.random() < self.free_prob:
            self._phase = "free"
            self._waypoint = rng.uniform(40.0, WORLD_SIZE - 40.0, size=2)
            self._steps_left = int(rng.integers(3, 15))
            return
        # contact point uniform along the T's outline (edge chosen by length)
        edges = np.roll(T_OUTLINE, -1, axis=0) - T_OUTLINE
        lengths = np.linalg.norm(edges, axis=1)
        bx, by, ba = float(state[2]), float(state[3]), float(state[4])
        centroid = _to_world(np.array([[0.0, 45.0]]), bx, by, ba)[0]
        to_centre = WORLD_SIZE / 2 - centroid
        near_wall = min(centroid.min(), WORLD_SIZE - centroid.max()) < 150.0
        for _ in range(8):
            i = rng.choice(len(edges), p=lengths / lengths.sum())
            push_dir = -_to_world(T_OUTLINE_NORMALS[i][None], 0.0, 0.0, ba)[0]
            # near a wall, mostly refuse pushes towards it: blocks jammed against walls teach
            # the model little and can be squeezed out of view
            if not near_wall or push_dir @ to_centre > 0 or rng.random() < 0.2:
                break
        self._contact_local = T_OUTLINE[i] + rng.uniform(0.05, 0.95) * edges[i]
        self._normal_local = T_OUTLINE_NORMALS[i]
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
