"""Point: a dot in a square moved by bounded displacements; a physics-free toy goal-reaching env.

It exercises the whole pipeline (data, latents, training, planning, evaluation) in seconds and with
no simulator installed: the state is the position, ``next = clip(position + action)`` to the box,
and the frame is the dot drawn with numpy.
"""
from __future__ import annotations

import numpy as np

from dinowm_rl.envs.base import GoalEnv, StatePolicy, goal_verdict, to_numpy

#: The position lives in the square [-BOX_HALF_SIDE, BOX_HALF_SIDE]^2.
BOX_HALF_SIDE = 1.0
COLOR_BACKGROUND = (255, 255, 255)
COLOR_DOT = (65, 105, 225)  # RoyalBlue, as PushT's pusher


class PointEnv(GoalEnv):
    """A 2-D point in the box ``[-1, 1]^2`` as a :class:`~dinowm_rl.envs.base.GoalEnv`.

    State (2,) and proprio (2,): the position ``[x, y]``. Action (2,): a displacement, clipped to
    ``[-action_max, action_max]``; the position is then clipped to the box. The frame is white with
    a blue dot, ``x`` along columns and ``y`` down the rows.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each displacement coordinate, in box units.
        success_threshold: success when the distance to the goal position is below it.
        dot_radius: radius of the drawn dot, in box units (at least half a pixel's diagonal is
            drawn, so the dot shows at any ``render_size``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> env = PointEnv(render_size=28, seed=0)
        >>> td = env.reset(TensorDict({"state": torch.tensor([0.5, -0.5])}, []))
        >>> td = env.step(td.set("action", torch.tensor([0.05, 1.0])))["next"]
        >>> td["state"]  # the y displacement is clipped to 0.1
        tensor([ 0.5500, -0.4000])
        >>> td["pixels"].shape, td["pixels"].dtype
        (torch.Size([28, 28, 3]), torch.uint8)
    """

    def __init__(
        self,
        render_size: int = 224,
        seed: int | None = None,
        action_max: float = 0.1,
        success_threshold: float = 0.1,
        dot_radius: float = 0.08,
        **kwargs,
    ):
        if not (float(success_threshold) > 0):
            raise ValueError(f"env.success_threshold must be > 0, got {success_threshold!r}")
        if not (float(dot_radius) > 0):
            raise ValueError(f"env.dot_radius must be > 0, got {dot_radius!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.success_threshold = float(success_threshold)
        pixel_side = 2 * BOX_HALF_SIDE / self.render_size
        self.dot_radius = max(float(dot_radius), pixel_side / np.sqrt(2))
        # box coordinate of each pixel centre, the same for rows (y) and columns (x): (S,)
        self._pixel_centres = -BOX_HALF_SIDE + (np.arange(self.render_size) + 0.5) * pixel_side
        self._position = np.zeros(2, dtype=np.float32)
        self._finish_init(action_dim=2, proprio_dim=2, state_dim=2)

    def get_state(self) -> np.ndarray:
        """The position (2,), float32."""
        return self._position.copy()

    def set_state(self, state) -> None:
        """Put the point at ``state`` (2,); positions outside the box are clipped to it."""
        self._position = np.clip(self._state_array(state), -BOX_HALF_SIDE, BOX_HALF_SIDE).astype(np.float32)

    def _apply_action(self, action: np.ndarray) -> None:
        # float32 like the observed state, so that resetting to an observed state replays exactly
        self._position = np.clip(self._position + action, -BOX_HALF_SIDE, BOX_HALF_SIDE).astype(np.float32)

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        return state.copy()  # the position (2,)

    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3).

        Examples:
            >>> env = PointEnv(render_size=5, dot_radius=0.1)
            >>> env.set_state(np.array([0.0, 0.0]))
            >>> (env.render() != 255).any(-1).astype(int)
            array([[0, 0, 0, 0, 0],
                   [0, 0, 0, 0, 0],
                   [0, 0, 1, 0, 0],
                   [0, 0, 0, 0, 0],
                   [0, 0, 0, 0, 0]])
        """
        x, y = self._position.astype(np.float64)
        dx2 = (self._pixel_centres - x) ** 2  # (S,) along columns
        dy2 = (self._pixel_centres - y) ** 2  # (S,) along rows
        inside = dy2[:, None] + dx2[None, :] <= self.dot_radius**2  # (S, S)
        frame = np.empty((self.render_size, self.render_size, 3), dtype=np.uint8)
        frame[...] = COLOR_BACKGROUND
        frame[inside] = COLOR_DOT
        return frame

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform position in the box, float32 (2,)."""
        return rng.uniform(-BOX_HALF_SIDE, BOX_HALF_SIDE, size=2).astype(np.float32)

    def success_thresholds(self) -> dict[str, float]:
        return {"pos_dist": self.success_threshold}

    def score(self, goal_state, state) -> dict:
        """``success`` when ``pos_dist`` (the Euclidean distance) is below ``success_threshold``.

        Examples:
            >>> env = PointEnv(render_size=8, success_threshold=0.1)
            >>> env.score(np.array([0.0, 0.0]), np.array([0.06, 0.08]))
            {'success': False, 'pos_dist': 0.1}
        """
        pos_dist = np.linalg.norm(to_numpy(goal_state) - to_numpy(state), axis=-1)
        return goal_verdict(pos_dist < self.success_threshold, pos_dist=pos_dist)

    def make_explorer(self, seed: int) -> StatePolicy:
        """A random walk with momentum (:class:`PointExplorer`) for one trajectory."""
        return StatePolicy(PointExplorer(np.random.default_rng(seed), self.action_max))


class PointExplorer:
    """Random walk with momentum: smooth, varied paths that reach the whole box.

    The velocity is an AR(1) process, ``v <- momentum * v + sqrt(1 - momentum^2) * spread * noise``,
    so its stationary spread is ``spread`` whatever the momentum; a component that would leave the
    box is reflected instead of sticking to the wall. A callable ``explorer(state (2,)) -> action (2,)``.

    Args:
        rng: the trajectory's generator (all randomness comes from it).
        action_max: the env's action bound; actions are clipped to it.
        momentum: fraction of the velocity kept per step, in [0, 1).
        spread: stationary standard deviation of each velocity coordinate, as a fraction of ``action_max``.

    Examples:
        >>> explorer = PointExplorer(np.random.default_rng(0), action_max=0.1)
        >>> a = explorer(np.array([0.0, 0.0], dtype=np.float32))
        >>> a.shape, a.dtype, bool(np.all(np.abs(a) <= 0.1))
        ((2,), dtype('float32'), True)
    """

    def __init__(self, rng: np.random.Generator, action_max: float, momentum: float = 0.8, spread: float = 0.7):
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {momentum!r}")
        self.rng = rng
        self.action_max = float(action_max)
        self.momentum = float(momentum)
        self.spread = float(spread) * self.action_max
        self._velocity = rng.normal(0.0, self.spread, size=2)  # (2,), the first step has no history

    def __call__(self, state: np.ndarray) -> np.ndarray:
        kick = np.sqrt(1.0 - self.momentum**2) * self.rng.normal(0.0, self.spread, size=2)
        self._velocity = self.momentum * self._velocity + kick
        action = np.clip(self._velocity, -self.action_max, self.action_max)
        leaving = np.abs(state.astype(np.float64) + action) > BOX_HALF_SIDE
        self._velocity[leaving] *= -1.0
        action[leaving] *= -1.0
        return action.astype(np.float32)
