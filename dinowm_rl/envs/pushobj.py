"""PushObj: PushT with other block shapes, the paper's test of generalisation to unseen objects.

The paper (appendix, "Environment families") derives PushObj from PushT with "novel block shapes,
including Tetris-like blocks and a '+' shape", trains on four shapes and evaluates on two unseen ones,
and requires, as in PushT, that both the pusher and the object reach their goal poses. The authors'
PushT env builds the shapes "T", "small_tee", "L", "Z", "square", "I" and "+" (all but the T from
40 px cells, mass 1) but does not publish which four trained; our split (:data:`SHAPE_SETS`) is
"train" = the four tetrominoes L, Z, O (square) and I, and "test" = the T tetromino (``small_tee``)
and the five-cell ``plus``: both are unseen, and unlike every training shape both have a bar with a
cell sticking out of its middle.

Physics, rendering, the explorer and the success test are PushT's (:mod:`dinowm_rl.envs.pusht`); the
state appends the shape's index in :data:`SHAPE_NAMES`, so that ``set_state`` reproduces frames.
"""
from __future__ import annotations

import numpy as np

from dinowm_rl.envs.base import goal_verdict, to_numpy
from dinowm_rl.envs.pusht import (
    SUCCESS_ANGLE_THRESHOLD,
    SUCCESS_POS_THRESHOLD,
    T_SHAPE,
    BlockShape,
    PushTEnv,
    pose_distances,
)


def _box(x0: float, y0: float, x1: float, y1: float) -> tuple:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


#: The shapes, each in a frame whose origin is its centre (of symmetry, where it has one), y down.
#: The tetrominoes and the plus are made of 40 px cells, as the authors' env builds them (``scale=40``).
SHAPES: dict[str, BlockShape] = {
    "T": T_SHAPE,  # PushT's T (30 px cells, origin at the middle of the bar's top edge)
    "L": BlockShape("L", (_box(-30, -50, 50, -10), _box(-30, -10, 10, 70))),
    "Z": BlockShape("Z", (_box(-60, -40, 20, 0), _box(-20, 0, 60, 40)), symmetry=2),
    "square": BlockShape("square", (_box(-40, -40, 40, 40),), symmetry=4),
    "I": BlockShape("I", (_box(-20, -80, 20, 80),), symmetry=2),
    "small_tee": BlockShape("small_tee", (_box(-60, -30, 60, 10), _box(-20, 10, 20, 50))),
    "plus": BlockShape("plus", (_box(-60, -20, 60, 20), _box(-20, -60, 20, -20), _box(-20, 20, 20, 60)),
                       symmetry=4),
}
#: Shape index (the state's last entry) -> name; append new shapes at the end to keep indices stable.
SHAPE_NAMES = tuple(SHAPES)
SHAPE_SETS = {
    "train": ("L", "Z", "square", "I"),
    "test": ("small_tee", "plus"),
    "all": SHAPE_NAMES,
}
_SYMMETRY = np.array([SHAPES[name].symmetry for name in SHAPE_NAMES])  # (n_shapes,)


def shape_set(shapes) -> tuple[str, ...]:
    """The shape names of the ``shapes`` option: a set name of :data:`SHAPE_SETS` or a list of names.

    Examples:
        >>> shape_set("test"), shape_set(["I", "plus"])
        (('small_tee', 'plus'), ('I', 'plus'))
    """
    if isinstance(shapes, str):
        if shapes not in SHAPE_SETS:
            raise ValueError(f"env.shapes must be one of {tuple(SHAPE_SETS)} or a list of {SHAPE_NAMES}, got {shapes!r}")
        return SHAPE_SETS[shapes]
    names = tuple(str(name) for name in shapes)
    unknown = [name for name in names if name not in SHAPES]
    if unknown or not names:
        raise ValueError(f"env.shapes lists unknown shapes {unknown} (known: {SHAPE_NAMES})" if unknown
                         else "env.shapes must name at least one shape")
    return names


class PushObjEnv(PushTEnv):
    """PushT with a block drawn per episode from a set of shapes, as a :class:`~dinowm_rl.envs.base.GoalEnv`.

    State (8,): PushT's ``[agent_xy, block_xy, block_angle, agent_vxy]`` plus ``shape``, the block's
    index in :data:`SHAPE_NAMES` (a float holding an integer). The block pose is the pose of the shape's
    frame (its centre; PushT's convention for the T). Proprio (4,) and action (2,) are PushT's.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        shapes: the shapes :meth:`sample_state` draws from (uniformly): ``"train"`` (L, Z, square, I),
            ``"test"`` (small_tee, plus; the evaluation env's, via the yaml's ``eval_options``),
            ``"all"``, or a list of names. ``set_state`` accepts every shape of :data:`SHAPES`.
        **options: PushT's (``action_max``, ``friction``, ``pusher``, ``keep_agent_inside``, ``supersample``).

    Success is PushT's (``pos_dist < 20`` on pusher and block positions, ``angle_dist < pi / 9``), with
    the angle compared modulo the shape's symmetry (a square turned by 90 degrees is the same picture),
    and only between states of the same shape.

    Examples:
        >>> env = PushObjEnv(render_size=32, seed=0, shapes="test")
        >>> env.state_dim, env.proprio_dim, env.action_dim
        (8, 4, 2)
        >>> SHAPE_NAMES[int(env.reset()["state"][7])] in ("small_tee", "plus")
        True
    """

    _n_state = 8

    def __init__(self, render_size: int = 224, seed: int | None = None, shapes="train", **options):
        self.shapes = shape_set(shapes)  # before PushTEnv's init, which draws a first state
        super().__init__(render_size=render_size, seed=seed, **options)

    def block_shape_of(self, state: np.ndarray) -> BlockShape:
        """The block of a state, from its last entry; a clear error for a non-shape index."""
        index = float(state[7])
        if index != int(index) or not 0 <= index < len(SHAPE_NAMES):
            raise ValueError(f"PushObj state[7] must be a shape index in 0..{len(SHAPE_NAMES) - 1}, got {index}")
        return SHAPES[SHAPE_NAMES[int(index)]]

    def get_state(self) -> np.ndarray:
        """PushT's 7 entries and the shape index, float32 (8,)."""
        return np.append(super().get_state(), np.float32(SHAPE_NAMES.index(self._shape.name)))

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A shape drawn uniformly from ``shapes``, then a PushT start (pusher off the block, block
        inside the walls) for it, float32 (8,).

        Examples:
            >>> env = PushObjEnv(render_size=16, shapes=["plus"])
            >>> state = env.sample_state(np.random.default_rng(0))
            >>> state.shape, SHAPE_NAMES[int(state[7])]
            ((8,), 'plus')
        """
        name = self.shapes[int(rng.integers(len(self.shapes)))]
        return self._with_shape(self._sample_pose(rng, SHAPES[name]), name)

    def sample_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A random start and an independent random goal pose of the same shape (the ``random`` goal
        source; ``explore``, PushObj's, uses the start only)."""
        start = self.sample_state(rng)
        name = SHAPE_NAMES[int(start[7])]
        return start, self._with_shape(self._sample_pose(rng, SHAPES[name]), name)

    @staticmethod
    def _with_shape(pose: np.ndarray, name: str) -> np.ndarray:
        return np.append(pose, np.float32(SHAPE_NAMES.index(name))).astype(np.float32)

    def score(self, goal_state, state) -> dict:
        """PushT's test with the angle modulo the goal shape's symmetry; fails across shapes.

        Examples:
            >>> env = PushObjEnv(render_size=16)
            >>> goal = np.array([100, 100, 250, 250, 0.0, 0, 0, SHAPE_NAMES.index("square")])
            >>> turned = goal.copy(); turned[4] = np.pi / 2  # a square turned by 90 degrees
            >>> env.score(goal, turned)["success"], env.score(goal, turned)["angle_dist"]
            (True, 0.0)
        """
        g, s = to_numpy(goal_state), to_numpy(state)
        symmetry = _SYMMETRY[g[..., 7].astype(int)]
        pos_dist, angle_dist = pose_distances(g, s, symmetry)
        success = (pos_dist < SUCCESS_POS_THRESHOLD) & (angle_dist < SUCCESS_ANGLE_THRESHOLD) & (g[..., 7] == s[..., 7])
        return goal_verdict(success, pos_dist=pos_dist, angle_dist=angle_dist)
