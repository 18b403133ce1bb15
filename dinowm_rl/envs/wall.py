"""Wall: a dot in a square arena split into two rooms by a vertical wall with a door (DINO-WM's "Wall").

No physics library: the dot moves by bounded displacements and slides along walls. Sizes follow
the authors' ``env/wall`` (a 65 x 65 px grid, 1-px border walls on pixel lines 4 and 60, a 7-px wall
centred on column 32 with a 9-px door centred on row 30, a Gaussian dot of std 1.7 px, ``next =
position + 2 * action``), in arena units: the arena is ``[0, 65]^2`` with the authors' pixel ``i``
covering ``[i, i + 1]``, so an authors' position ``p`` is ``p + 0.5`` here. The free space is the box
``[5, 60]^2`` minus the wall ``wall_x -+ 3.5`` outside the door ``door_y -+ door_half_height``.
Frames are drawn at any ``render_size`` by sampling the arena at pixel centres; at 65 px they are
the authors' frames (white, black walls, a red dot hidden behind walls).
"""
from __future__ import annotations

import numpy as np

from dinowm_rl.envs.base import GoalEnv, StatePolicy, goal_verdict, to_numpy

ARENA_SIZE = 65.0  # the arena [0, 65]^2 fills the frame
BOX_LO, BOX_HI = 5.0, 60.0  # inner faces of the border walls (authors' pixel lines 4 and 60)
BORDER_LINES = ((4.0, 5.0), (60.0, 61.0))  # drawn border walls, full-length rows and columns
WALL_HALF_WIDTH = 3.5  # the authors' wall_width=6 covers columns wall_x - 3 .. wall_x + 3
WALL_X, DOOR_Y = 32.5, 30.5  # the fixed layout (authors' fix_wall_location=32, fix_door_location=30)
DOOR_HALF_HEIGHT = 4.5  # the authors' door_space=4 opens rows door_y - 4 .. door_y + 4
DOT_STD = 1.7  # std of the drawn Gaussian dot
ACTION_SCALE = 2.0  # displacement = ACTION_SCALE * action, as the authors' env steps
SUCCESS_THRESHOLD = 4.5  # the authors' eval_state: ||xy goal - now|| < 4.5
SAMPLE_MARGIN = 2.9  # random positions keep 2 x DOT_STD from the authors' wall pixel centres
DOOR_SEEKING = 0.25  # share of explorer trajectories steering for the door (0: the paper's pure random walk)
#: WallRandom's layout grid: the authors' wall_padding=20 and door_padding=10 on the 65-px grid
RANDOM_WALL_X = np.arange(20, 45) + 0.5  # 25 wall positions, 20.5 .. 44.5
RANDOM_DOOR_Y = np.arange(10, 55) + 0.5  # 45 door positions, 10.5 .. 54.5
#: held-out block of the layout grid: layouts with wall_x AND door_y in these ranges are test only
TEST_WALL_X, TEST_DOOR_Y = (28.5, 36.5), (24.5, 40.5)
LAYOUT_SETS = ("train", "test", "all")
#: state = [x, y, wall_x, door_y, door_half_height]
STATE_DIM = 5


def move_dot(x: float, y: float, dx: float, dy: float, wall_x: float, door_y: float, door_half_height: float):
    """Move one dot by ``(dx, dy)``, stopping each coordinate at the first wall face it hits.

    The move is the segment ``p -> p + d``; at its first wall contact the blocked coordinate stops
    on the face and the other goes on (the dot slides along the wall). Every face crossing on the
    segment is tested, so no move tunnels through a wall, however long. Plain floats: the env
    steps one dot at a time (the oracle planner ~10^5 times per plan), where numpy's per-call
    overhead would cost 50x more; :func:`move_dots` maps it over arrays. Returns ``(x, y)``.

    Examples:
        >>> move_dot(20.0, 10.0, 20.0, 1.0, 32.5, 30.5, 4.5)  # the wall is x in [29, 36] outside y in [26, 35]
        (29.0, 11.0)
        >>> move_dot(20.0, 30.0, 20.0, 1.0, 32.5, 30.5, 4.5)  # through the door
        (40.0, 31.0)
    """
    wl, wr = wall_x - WALL_HALF_WIDTH, wall_x + WALL_HALF_WIDTH  # the wall's side faces
    dl, dh = door_y - door_half_height, door_y + door_half_height  # the door's edges
    x, y = _into_free(x, y, wl, wr, dl, dh)
    for _ in range(3):  # each contact stops one coordinate: at most two contacts, then a free move
        qx, qy = x + dx, y + dy
        hits = []  # (time in [0, 1], blocked axis, face coordinate)
        if qx < BOX_LO or qx > BOX_HI:  # the border walls
            face = BOX_LO if qx < BOX_LO else BOX_HI
            hits.append(((face - x) / dx, 0, face))
        if qy < BOX_LO or qy > BOX_HI:
            face = BOX_LO if qy < BOX_LO else BOX_HI
            hits.append(((face - y) / dy, 1, face))
        if x <= wl < qx or qx < wr <= x:  # into the wall's side: blocked outside the open door
            face = wl if x <= wl else wr
            t = (face - x) / dx
            if not dl < y + t * dy < dh:  # the corners belong to the wall
                hits.append((t, 0, face))
        if qy < dl <= y or y <= dh < qy:  # out of the door's edge, blocked inside the wall's span
            face = dl if qy < dl else dh
            t = (face - y) / dy
            if wl < x + t * dx < wr:
                hits.append((t, 1, face))
        if not hits:
            return _into_free(qx, qy, wl, wr, dl, dh)
        t, axis, face = min(hits)  # the first contact (ties: x first, y at the next pass)
        t = max(t, 0.0)
        x, y, dx, dy = x + t * dx, y + t * dy, (1.0 - t) * dx, (1.0 - t) * dy
        if axis == 0:
            x, dx = face, 0.0  # exactly on the face, so that no rounding puts it inside
        else:
            y, dy = face, 0.0
    return _into_free(x, y, wl, wr, dl, dh)


def _into_free(x: float, y: float, wl: float, wr: float, dl: float, dh: float) -> tuple[float, float]:
    """``(x, y)`` clipped to the box and, if inside the wall, moved onto its nearest face."""
    x, y = min(max(x, BOX_LO), BOX_HI), min(max(y, BOX_LO), BOX_HI)
    if wl < x < wr and not dl <= y <= dh:
        edge = dl if y < dl else dh
        shortest = min(x - wl, wr - x, abs(y - edge))
        if shortest == x - wl:
            x = wl
        elif shortest == wr - x:
            x = wr
        else:
            y = edge
    return float(x), float(y)


def move_dots(positions, displacements, layouts) -> np.ndarray:
    """:func:`move_dot` over arrays: ``positions`` (..., 2), ``displacements`` (..., 2) and
    ``layouts`` (..., 3) = ``[wall_x, door_y, door_half_height]`` (broadcast); float64 (..., 2).

    Examples:
        >>> move_dots(np.array([[20.0, 10.0], [20.0, 30.0]]), np.array([20.0, 1.0]), np.array([32.5, 30.5, 4.5]))
        array([[29., 11.],
               [40., 31.]])
    """
    p, d, lay = (np.asarray(a, dtype=np.float64) for a in (positions, displacements, layouts))
    batch = np.broadcast_shapes(p.shape[:-1], d.shape[:-1], lay.shape[:-1])
    rows = zip(*(np.broadcast_to(a, (*batch, a.shape[-1])).reshape(-1, a.shape[-1]).tolist() for a in (p, d, lay)))
    moved = [move_dot(*position, *displacement, *layout) for position, displacement, layout in rows]
    return np.array(moved, dtype=np.float64).reshape(*batch, 2)


def room_of(states) -> np.ndarray:
    """-1 left of the wall, +1 right of it, 0 in the doorway, for states (..., 5).

    Examples:
        >>> room_of(np.array([[10.0, 30, 32.5, 30.5, 4.5], [32.0, 30, 32.5, 30.5, 4.5]]))
        array([-1,  0])
    """
    s = to_numpy(states)
    x, wall_x = s[..., 0], s[..., 2]
    return np.where(x < wall_x - WALL_HALF_WIDTH, -1, np.where(x > wall_x + WALL_HALF_WIDTH, 1, 0))


def layout_grid(layouts: str = "train", test_wall_x=TEST_WALL_X, test_door_y=TEST_DOOR_Y) -> np.ndarray:
    """WallRandom's ``(wall_x, door_y)`` pairs (K, 2) of one set: ``train``, ``test`` or ``all``.

    The grid is every wall position of :data:`RANDOM_WALL_X` with every door position of
    :data:`RANDOM_DOOR_Y` (1125 layouts). ``test`` is the block with ``wall_x`` in ``test_wall_x``
    AND ``door_y`` in ``test_door_y`` (inclusive ranges), ``train`` the rest: disjoint, and each
    test layout is a wall/door combination never seen in training, though each of its wall and door
    positions is seen with other partners (the authors' ``exclude_*_train``/``only_*_val`` split).

    Examples:
        >>> [len(layout_grid(s)) for s in ("train", "test", "all")]
        [972, 153, 1125]
    """
    if layouts not in LAYOUT_SETS:
        raise ValueError(f"env.layouts must be one of {LAYOUT_SETS}, got {layouts!r}")
    ranges = {}
    for name, value in (("test_wall_x", test_wall_x), ("test_door_y", test_door_y)):
        lo_hi = np.asarray(value, dtype=np.float64)
        if lo_hi.shape != (2,) or not lo_hi[0] <= lo_hi[1]:
            raise ValueError(f"env.{name} must be an inclusive range [low, high] with low <= high, got {value!r}")
        ranges[name] = lo_hi
    wall_x, door_y = (g.ravel() for g in np.meshgrid(RANDOM_WALL_X, RANDOM_DOOR_Y, indexing="ij"))
    (wx0, wx1), (dy0, dy1) = ranges["test_wall_x"], ranges["test_door_y"]
    test = (wall_x >= wx0) & (wall_x <= wx1) & (door_y >= dy0) & (door_y <= dy1)
    keep = {"train": ~test, "test": test, "all": np.ones_like(test)}[layouts]
    if not keep.any() or (layouts != "all" and keep.all()):
        raise ValueError(f"env.test_wall_x={test_wall_x!r} and env.test_door_y={test_door_y!r} leave the "
                         f"train or test layout set empty")
    return np.stack([wall_x[keep], door_y[keep]], axis=1)


class WallEnv(GoalEnv):
    """DINO-WM's Wall as a :class:`~dinowm_rl.envs.base.GoalEnv`: one fixed wall with a door.

    State (5,): ``[x, y, wall_x, door_y, door_half_height]`` in arena units (the layout travels with
    the state, so ``set_state`` reproduces any frame). Proprio (2,): ``[x, y]``. Action (2,): the
    displacement is ``2 * action`` (the authors' scale), each coordinate clipped to ``action_max``.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each action coordinate (the dot moves at most 2 x this per coordinate).
        success_threshold: success when the dot is closer than this to the goal position.
        wall_x, door_y: centre of the wall (x) and of its door (y), arena units.
        door_half_height: half the door's opening, arena units.
        dot_std: std of the drawn Gaussian dot, arena units.
        door_seeking: share of explorer trajectories that steer for the door (:class:`WallExplorer`);
            0 gives the paper's pure random walk, where ~5 % of 50-step trajectories change room
            (~23 % with the default 0.25).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> env = WallEnv(render_size=64, seed=0)
        >>> td = env.reset(TensorDict({"state": torch.tensor([26.0, 10.0, 32.5, 30.5, 4.5])}, []))
        >>> td = env.step(td.set("action", torch.tensor([1.0, 0.5])))["next"]
        >>> td["state"][:2]  # moved by 2 x the action
        tensor([28., 11.])
        >>> env.step(td.set("action", torch.tensor([1.0, 0.5])))["next", "state"][:2]  # x stops at the wall (29)
        tensor([29., 12.])
    """

    def __init__(self, render_size: int = 224, seed: int | None = None, action_max: float = 1.0,
                 success_threshold: float = SUCCESS_THRESHOLD, wall_x: float = WALL_X, door_y: float = DOOR_Y,
                 door_half_height: float = DOOR_HALF_HEIGHT, dot_std: float = DOT_STD,
                 door_seeking: float = DOOR_SEEKING, **kwargs):
        self._setup(render_size, seed, action_max, success_threshold, door_half_height, dot_std, door_seeking,
                    np.array([[wall_x, door_y]], dtype=np.float64), kwargs)

    def _setup(self, render_size, seed, action_max, success_threshold, door_half_height, dot_std, door_seeking,
               layouts, kwargs):
        for name, value in (("success_threshold", success_threshold), ("dot_std", dot_std)):
            if not float(value) > 0:
                raise ValueError(f"env.{name} must be > 0, got {value!r}")
        if not 0.0 <= float(door_seeking) <= 1.0:
            raise ValueError(f"env.door_seeking must be in [0, 1], got {door_seeking!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.success_threshold, self.dot_std = float(success_threshold), float(dot_std)
        self.door_seeking = float(door_seeking)
        self.door_half_height = float(door_half_height)
        for wall_x, door_y in layouts:
            check_layout(wall_x, door_y, self.door_half_height)
        self.layouts = layouts  # (K, 2) the [wall_x, door_y] pairs episodes draw from
        self._centres = (np.arange(self.render_size) + 0.5) * ARENA_SIZE / self.render_size  # (S,) pixel centres
        self._backgrounds: dict[tuple, tuple] = {}
        self._state = np.zeros(STATE_DIM, dtype=np.float32)
        self._finish_init(action_dim=2, proprio_dim=2, state_dim=STATE_DIM)

    # ------------------------------------------------------------------ state
    def get_state(self) -> np.ndarray:
        """``[x, y, wall_x, door_y, door_half_height]`` (5,), float32."""
        return self._state.copy()

    def set_state(self, state) -> None:
        """Enter ``state`` (5,): its layout, and its position moved into the free space if needed."""
        s = self._state_array(state)
        check_layout(*s[2:])
        wall_x, door_y, half = s[2:]
        s[:2] = _into_free(s[0], s[1], wall_x - WALL_HALF_WIDTH, wall_x + WALL_HALF_WIDTH, door_y - half, door_y + half)
        self._state = s.astype(np.float32)

    def _apply_action(self, action: np.ndarray) -> None:
        x, y, wall_x, door_y, half = self._state.tolist()
        dx, dy = ACTION_SCALE * action
        self._state[:2] = move_dot(x, y, float(dx), float(dy), wall_x, door_y, half)  # float32, as observed

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        return state[:2].copy()

    # ----------------------------------------------------------------- render
    def _background(self, layout: tuple) -> tuple[np.ndarray, np.ndarray]:
        """The frame without the dot (S, S, 3) and its wall pixels (S, S) bool, cached per layout.

        A pixel is wall when its centre is; a border line keeps at least the pixel under its
        middle, so it shows at any size."""
        if layout not in self._backgrounds:
            c, size = self._centres, self.render_size
            wall_x, door_y, half = layout
            lines = np.zeros(size, dtype=bool)
            for lo, hi in BORDER_LINES:
                lines |= (c >= lo) & (c <= hi)
                lines[min(int((lo + hi) / 2 * size / ARENA_SIZE), size - 1)] = True
            wall_cols = (c >= wall_x - WALL_HALF_WIDTH) & (c <= wall_x + WALL_HALF_WIDTH)
            door_rows = (c > door_y - half) & (c < door_y + half)
            walls = lines[None, :] | lines[:, None] | (wall_cols[None, :] & ~door_rows[:, None])  # (S, S)
            frame = np.full((size, size, 3), 255, dtype=np.uint8)
            frame[walls] = 0
            if len(self._backgrounds) >= 64:  # random layouts: keep the cache small
                self._backgrounds.clear()
            self._backgrounds[layout] = (frame, walls)
        return self._backgrounds[layout]

    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3): x along columns, y down the rows.

        The dot's intensity ``I`` is a Gaussian of std ``dot_std`` with its brightest pixel 1 (as the
        authors normalise it); green and blue are ``255 - int(255 I)`` off the walls, so the dot is
        red and hidden behind walls. Only the pixels where ``int(255 I) > 0`` are computed.

        Examples:
            >>> env = WallEnv(render_size=65)
            >>> env.set_state(np.array([10.5, 40.5, 32.5, 30.5, 4.5]))
            >>> frame = env.render()
            >>> frame[40, 10].tolist(), frame[40, 32].tolist(), frame[30, 32].tolist()  # dot, wall, door
            ([255, 0, 0], [0, 0, 0], [255, 255, 255])
        """
        x, y, wall_x, door_y, half = self._state.tolist()
        background, walls = self._background((wall_x, door_y, half))
        frame = background.copy()
        gx = np.exp(-((self._centres - x) ** 2) / (2 * self.dot_std**2))  # (S,) along columns
        gy = np.exp(-((self._centres - y) ** 2) / (2 * self.dot_std**2))  # (S,) along rows
        gx, gy = gx / gx.max(), gy / gy.max()
        cols, rows = np.nonzero(gx * 255 >= 1)[0], np.nonzero(gy * 255 >= 1)[0]  # the dot's window
        window = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        fade = 255 - (np.outer(gy[window[0]], gx[window[1]]) * 255).astype(np.uint8)  # (h, w)
        fade[walls[window]] = 0
        frame[window][..., 1] = fade
        frame[window][..., 2] = fade
        return frame

    # ------------------------------------------------------- sampling, scoring
    def _draw_layout(self, rng: np.random.Generator) -> np.ndarray:
        """``[wall_x, door_y, door_half_height]`` (3,) of a new episode."""
        wall_x, door_y = self.layouts[rng.integers(len(self.layouts))] if len(self.layouts) > 1 else self.layouts[0]
        return np.array([wall_x, door_y, self.door_half_height])

    @staticmethod
    def _position_in_room(rng: np.random.Generator, layout: np.ndarray, room: int) -> np.ndarray:
        """A uniform position (2,) in room -1 (left) or +1 (right), 2 dot stds off every wall."""
        wall_x = layout[0]
        lo, hi = (BOX_LO, wall_x - WALL_HALF_WIDTH) if room < 0 else (wall_x + WALL_HALF_WIDTH, BOX_HI)
        x = rng.uniform(lo + SAMPLE_MARGIN, hi - SAMPLE_MARGIN)
        y = rng.uniform(BOX_LO + SAMPLE_MARGIN, BOX_HI - SAMPLE_MARGIN)
        return np.array([x, y])

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A state of a new episode's layout, float32 (5,): a uniform position in a random room."""
        layout = self._draw_layout(rng)
        room = 1 if rng.random() < 0.5 else -1
        return np.concatenate([self._position_in_room(rng, layout, room), layout]).astype(np.float32)

    def sample_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(start_state, goal_state)``: one layout, start and goal in different rooms (the paper's protocol).

        Examples:
            >>> env = WallEnv(render_size=8)
            >>> start, goal = env.sample_episode(np.random.default_rng(0))
            >>> int(room_of(start) * room_of(goal)), bool((start[2:] == goal[2:]).all())
            (-1, True)
        """
        layout = self._draw_layout(rng)
        room = 1 if rng.random() < 0.5 else -1
        start, goal = self._position_in_room(rng, layout, room), self._position_in_room(rng, layout, -room)
        return (np.concatenate([start, layout]).astype(np.float32), np.concatenate([goal, layout]).astype(np.float32))

    def success_thresholds(self) -> dict[str, float]:
        return {"pos_dist": self.success_threshold}

    def score(self, goal_state, state) -> dict:
        """``success`` when ``pos_dist`` (the xy distance, arena units) is below ``success_threshold``.

        Examples:
            >>> env = WallEnv(render_size=8)
            >>> env.score(np.array([40.0, 20, 32.5, 30.5, 4.5]), np.array([43.0, 24, 32.5, 30.5, 4.5]))
            {'success': False, 'pos_dist': 5.0}
        """
        pos_dist = np.linalg.norm(to_numpy(goal_state)[..., :2] - to_numpy(state)[..., :2], axis=-1)
        return goal_verdict(pos_dist < self.success_threshold, pos_dist=pos_dist)

    def object_moved(self, first_state, last_state) -> bool:
        """Wall has no object: the data statistic counts trajectories that END in the other room."""
        return bool(room_of(first_state) * room_of(last_state) < 0)

    def make_explorer(self, seed: int) -> StatePolicy:
        """A random walk of the heading with random speeds (:class:`WallExplorer`) for one trajectory."""
        return StatePolicy(WallExplorer(np.random.default_rng(seed), self.action_max, self.door_seeking))


def check_layout(wall_x: float, door_y: float, door_half_height: float) -> None:
    """Refuse layouts whose rooms or door do not fit in the box (both rooms keep room to sample in)."""
    room = 2 * SAMPLE_MARGIN
    if not (BOX_LO + room < wall_x - WALL_HALF_WIDTH and wall_x + WALL_HALF_WIDTH < BOX_HI - room):
        raise ValueError(f"env.wall_x must leave both rooms at least {room} wide inside [{BOX_LO}, {BOX_HI}], "
                         f"got {wall_x!r}")
    if not (door_half_height > 0 and BOX_LO <= door_y - door_half_height and door_y + door_half_height <= BOX_HI):
        raise ValueError(f"env.door_y -+ env.door_half_height must be a door inside [{BOX_LO}, {BOX_HI}], "
                         f"got door_y={door_y!r}, door_half_height={door_half_height!r}")


class RandomWallEnv(WallEnv):
    """WallRandom: the wall and door positions are drawn per episode from a layout set.

    ``layouts="train"`` (data) and ``"test"`` (evaluation: the env yaml's ``eval_options``) are
    disjoint sets of :func:`layout_grid`; ``"all"`` is both. A layout is drawn uniformly from the
    set in :meth:`sample_state` and :meth:`sample_episode`, so every random start (``reset()``)
    is a new layout.

    Examples:
        >>> env = RandomWallEnv(render_size=16, seed=0, layouts="test")
        >>> layouts = {tuple(env.sample_state(np.random.default_rng(i))[2:4]) for i in range(50)}
        >>> len(layouts) > 10 and layouts <= {tuple(p) for p in layout_grid("test").astype(np.float32)}
        True
    """

    def __init__(self, render_size: int = 224, seed: int | None = None, action_max: float = 1.0,
                 success_threshold: float = SUCCESS_THRESHOLD, layouts: str = "train", test_wall_x=TEST_WALL_X,
                 test_door_y=TEST_DOOR_Y, door_half_height: float = DOOR_HALF_HEIGHT, dot_std: float = DOT_STD,
                 door_seeking: float = DOOR_SEEKING, **kwargs):
        self._setup(render_size, seed, action_max, success_threshold, door_half_height, dot_std, door_seeking,
                    layout_grid(layouts, test_wall_x, test_door_y), kwargs)
        self.layout_set = layouts


class WallExplorer:
    """Random actions, temporally correlated: the authors' Wall data generator, bouncing off walls.

    The heading does a random walk (von Mises steps of concentration ``1 / angle_noise``) and each
    step's length is a truncated normal (mean 1, std 0.4, in [0.2, 1.8] arena units), as in the
    authors' ``generate_actions``. A move that a wall would block reflects the heading's blocked
    component instead, so the dot keeps wandering rather than pressing on a wall. With probability
    ``door_seeking`` the trajectory's heading is also pulled (by ``pull`` of the angle per step)
    toward a point before the door, then one past it, until the dot is in the other room: a free
    walk of 50 steps changes room in only ~5 % of trajectories (the authors' code also has a
    door-crossing generator, ``generate_cross_wall_state_and_actions``).
    A callable ``explorer(state (5,)) -> action (2,)``.

    Examples:
        >>> explorer = WallExplorer(np.random.default_rng(0), action_max=1.0)
        >>> a = explorer(np.array([20.0, 30.0, 32.5, 30.5, 4.5], dtype=np.float32))
        >>> a.shape, a.dtype, bool(0.1 <= np.linalg.norm(a) <= 0.9)
        ((2,), dtype('float32'), True)
    """

    def __init__(self, rng: np.random.Generator, action_max: float, door_seeking: float = 0.0,
                 angle_noise: float = 0.2, step_mean: float = 1.0, step_std: float = 0.4,
                 step_range: tuple = (0.2, 1.8), pull: float = 0.5):
        self.rng, self.action_max = rng, float(action_max)
        self.kappa, self.pull = 1.0 / float(angle_noise), float(pull)
        self.step_mean, self.step_std, self.step_range = float(step_mean), float(step_std), step_range
        self.heading = rng.uniform(0.0, 2 * np.pi)
        self.seeking = bool(rng.random() < door_seeking)
        self._waypoints: list | None = None  # [(x, y) before the door, (x, y) past it], on the first call

    def _step_length(self) -> float:
        while True:  # rejection sampling of the truncated normal
            length = self.rng.normal(self.step_mean, self.step_std)
            if self.step_range[0] <= length <= self.step_range[1]:
                return length

    def _steer(self, s: np.ndarray) -> None:
        """Pull the heading toward the next door waypoint; stop seeking once in the other room."""
        x, y, wall_x, door_y, half = s
        if self._waypoints is None:
            self._side = 1 if x > wall_x else -1  # the start room
            target_y = door_y + self.rng.uniform(-0.5, 0.5) * half
            offset = WALL_HALF_WIDTH + 3.0
            self._waypoints = [(wall_x + self._side * offset, target_y), (wall_x - self._side * offset, target_y)]
        room = int(room_of(s))
        if room == -self._side:
            self.seeking = False
            return
        (near_x, near_y), far = self._waypoints[0], self._waypoints[-1]
        if room == 0 or np.hypot(x - near_x, y - near_y) < 2:  # at the door: head past it
            self._waypoints = [far]
        tx, ty = self._waypoints[0]
        turn = (np.arctan2(ty - y, tx - x) - self.heading + np.pi) % (2 * np.pi) - np.pi
        self.heading += self.pull * turn

    def __call__(self, state: np.ndarray) -> np.ndarray:
        s = state.astype(np.float64)
        self.heading += self.rng.vonmises(0.0, self.kappa)
        if self.seeking:
            self._steer(s)
        length = self._step_length()
        move = length * np.array([np.cos(self.heading), np.sin(self.heading)])
        moved = np.array(move_dot(*s[:2].tolist(), *move.tolist(), *s[2:].tolist())) - s[:2]
        blocked = np.abs(moved) < np.abs(move) - 1e-9  # (2,) components a wall stops
        if blocked.any():
            move[blocked] *= -1.0
            self.heading = np.arctan2(move[1], move[0])
        return np.clip(move / ACTION_SCALE, -self.action_max, self.action_max).astype(np.float32)
