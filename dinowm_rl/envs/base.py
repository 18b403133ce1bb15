"""The goal-reaching environment protocol, as an abstract TorchRL environment.

Every registry env is a :class:`GoalEnv`: an unbatched cpu ``EnvBase`` whose observations are
``pixels`` (uint8 (S, S, 3)), ``proprio`` and ``state`` (float32), whose action ``action`` is a float32
vector in raw env units under a symmetric ``Bounded`` spec, with a constant zero reward and
episodes that never end by themselves (callers truncate them). Planning, data collection and
evaluation use only the instance API below, never attributes of the env class.

A subclass writes the physics and the picture; the TorchRL plumbing (specs, seeding, reset from a
given ``state``, clipping actions, packing observations) lives here once. It implements

* ``get_state``/``set_state``, ``render`` and ``_proprio(state)``: the env's full state vector, its
  frame, and the proprioception read off a state;
* ``_apply_action(action)``: advance one control step with a clipped float64 action;
* ``sample_state(rng)``, ``score(goal_state, state)`` and ``make_explorer(seed)``;

and calls ``super().__init__(render_size, seed, action_max)`` first and
``self._finish_init(action_dim=..., proprio_dim=..., state_dim=...)`` last in its ``__init__``.
"""
from __future__ import annotations

import abc
from typing import Callable

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


def to_numpy(x, dtype=np.float64) -> np.ndarray:
    """A tensor or array-like as a numpy array of ``dtype`` (tensors are detached and moved to cpu).

    Examples:
        >>> to_numpy(torch.tensor([1.5, 2.0])).dtype
        dtype('float64')
    """
    return np.asarray(x.detach().cpu() if torch.is_tensor(x) else x, dtype=dtype)


def goal_verdict(success, **distances) -> dict:
    """The dict :meth:`GoalEnv.score` returns: ``success`` plus distances named ``*_dist``.

    Unbatched inputs (0-d arrays) become a Python ``bool`` and ``float``s, batched ones stay arrays.

    Examples:
        >>> goal_verdict(np.array(True), pos_dist=np.array(0.5))
        {'success': True, 'pos_dist': 0.5}
    """
    bad = [k for k in distances if not k.endswith("_dist")]
    if bad:
        raise ValueError(f"score distances must be named '*_dist', got {bad}")
    if np.ndim(success) == 0:
        return {"success": bool(success), **{k: float(v) for k, v in distances.items()}}
    return {"success": np.asarray(success), **{k: np.asarray(v) for k, v in distances.items()}}


def wrap_angle(angle):
    """Map angles to [-pi, pi).

    Examples:
        >>> round(float(wrap_angle(2 * np.pi - 0.05)), 6)
        -0.05
    """
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


class RandomActions:
    """i.i.d. uniform actions in ``[-action_max, action_max]^action_dim``; a callable ``state -> action``
    (the paper's "fully random" explorer; wrap it in :class:`StatePolicy`).

    Examples:
        >>> explore = RandomActions(np.random.default_rng(0), action_dim=2, action_max=1.0)
        >>> a = explore(np.zeros(4, dtype=np.float32))
        >>> a.shape, a.dtype, bool(np.all(np.abs(a) <= 1.0))
        ((2,), dtype('float32'), True)
    """

    def __init__(self, rng: np.random.Generator, action_dim: int, action_max: float):
        self.rng = rng
        self.action_dim = int(action_dim)
        self.action_max = float(action_max)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-self.action_max, self.action_max, size=self.action_dim).astype(np.float32)


class StatePolicy(TensorDictModuleBase):
    """A TensorDict policy around a numpy ``act(state (s,)) -> action (a,)`` callable.

    It reads ``state`` and writes ``action`` (float32, raw env units), so it is the ``policy`` of
    ``env.rollout(steps, policy)``. The callable keeps its own per-trajectory memory, so build a new
    policy for every trajectory. Unbatched: one env, ``state`` of shape (s,).

    Examples:
        >>> policy = StatePolicy(lambda state: -state)
        >>> policy(TensorDict(state=torch.tensor([1.0, 2.0])))["action"]
        tensor([-1., -2.])
    """

    def __init__(self, act: Callable[[np.ndarray], np.ndarray]):
        super().__init__()
        self.in_keys = ["state"]
        self.out_keys = ["action"]
        self.act = act

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get("state").detach().cpu().numpy()
        action = np.asarray(self.act(state), dtype=np.float32)  # (a,)
        return tensordict.set("action", torch.as_tensor(action, device=tensordict.device))


class GoalEnv(EnvBase):  # EnvBase's metaclass is an ABCMeta: abstract methods are enforced
    """A goal-reaching environment: state vectors in, frames out, a success test between states.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each action coordinate, in raw env units; larger actions are clipped.

    Reset: ``env.reset(TensorDict({"state": s}, []))`` starts from exactly ``s`` (``set_state=True``
    is accepted too, as TorchRL spells it); without a ``state`` entry the start is random.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> env = make_env("point", render_size=28, seed=0)
        >>> env.action_dim, env.proprio_dim, env.state_dim
        (2, 2, 2)
        >>> goal = env.sample_state(np.random.default_rng(1))
        >>> td = env.reset(TensorDict({"state": torch.as_tensor(goal)}, []))
        >>> env.score(goal, env.get_state())["success"]
        True
        >>> rollout = env.rollout(5, env.make_explorer(seed=0))
        >>> rollout["next", "pixels"].shape
        torch.Size([5, 28, 28, 3])
    """

    # reset(td, set_state=True) is honoured (a ``state`` entry is, with or without it)
    _supports_set_state = True
    #: The figure the paper reports for this env: ``"success"`` (success rate over episodes) or
    #: ``"chamfer"`` (mean ``chamfer_dist`` of :meth:`score`, lower is better; particle and rope envs).
    metric: str = "success"

    def __init__(self, render_size: int = 224, seed: int | None = None, action_max: float = 1.0, **kwargs):
        if isinstance(render_size, bool) or not isinstance(render_size, (int, np.integer)) or render_size <= 0:
            raise ValueError(f"env.render_size must be a positive int, got {render_size!r}")
        if not (float(action_max) > 0):
            raise ValueError(f"env.action_max must be > 0, got {action_max!r}")
        kwargs.setdefault("device", "cpu")
        super().__init__(batch_size=torch.Size([]), **kwargs)
        self.render_size = int(render_size)
        self.action_max = float(action_max)
        # Planning is reward-free (costs are latent distances to a goal); the reward is a constant 0.
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        # Episodes never end by themselves; callers truncate them.
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            shape=(),
        )
        self._set_seed(seed)

    def _finish_init(self, *, action_dim: int, proprio_dim: int, state_dim: int) -> None:
        """Declare the observation/action specs and enter a random start; the last line of a
        subclass ``__init__`` (the start needs the subclass's own attributes)."""
        S = self.render_size
        self.observation_spec = Composite(
            pixels=Bounded(0, 255, shape=(S, S, 3), dtype=torch.uint8),
            proprio=Unbounded(shape=(proprio_dim,), dtype=torch.float32),
            state=Unbounded(shape=(state_dim,), dtype=torch.float32),
            shape=(),
        )
        self.action_spec = Bounded(-self.action_max, self.action_max, shape=(action_dim,), dtype=torch.float32)
        self._reset_random()

    # ------------------------------------------------------------- dimensions
    @property
    def action_dim(self) -> int:
        return self.action_spec.shape[-1]

    @property
    def proprio_dim(self) -> int:
        return self.observation_spec["proprio"].shape[-1]

    @property
    def state_dim(self) -> int:
        return self.observation_spec["state"].shape[-1]

    # ------------------------------------------------------ what subclasses write
    @abc.abstractmethod
    def get_state(self) -> np.ndarray:
        """The full state, float32 (state_dim,); ``set_state(get_state())`` changes nothing."""

    @abc.abstractmethod
    def set_state(self, state) -> None:
        """Put the env exactly in ``state`` (state_dim,), an array or tensor."""

    @abc.abstractmethod
    def render(self) -> np.ndarray:
        """The current frame, uint8 (render_size, render_size, 3)."""

    @abc.abstractmethod
    def _proprio(self, state: np.ndarray) -> np.ndarray:
        """The proprioception (proprio_dim,) float32 of a state (state_dim,), as a new array."""

    @abc.abstractmethod
    def _apply_action(self, action: np.ndarray) -> None:
        """Advance one control step with ``action`` (action_dim,), float64, already clipped."""

    @abc.abstractmethod
    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A random valid state, float32 (state_dim,), drawn only from ``rng``.

        Random starts use it, and so does the "random" goal source (start and goal drawn
        independently, as the paper does for PointMaze, Wall and Reacher).
        """

    @abc.abstractmethod
    def score(self, goal_state, state) -> dict:
        """The success test between states (state_dim,) or batches (..., state_dim).

        Returns ``success`` (bool, or a bool array for batches) plus named distances whose keys end
        in ``_dist``; build it with :func:`goal_verdict`.
        """

    @abc.abstractmethod
    def make_explorer(self, seed: int) -> TensorDictModuleBase:
        """A scripted data-collection policy (reads ``state``, writes ``action``) for one trajectory;
        all its randomness comes from ``seed``. Usually a :class:`StatePolicy`."""

    def sample_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A random evaluation ``(start_state, goal_state)`` pair, drawn only from ``rng``.

        The ``random`` goal source uses both; the ``explore`` source uses the start only (its goal
        is where the env's explorer gets to). The default draws two independent
        :meth:`sample_state`; envs override it where the paper constrains the pair (Wall: start and
        goal in different rooms; Granular: the goal gathers the particles into a square).
        """
        return self.sample_state(rng), self.sample_state(rng)

    def success_thresholds(self) -> dict[str, float]:
        """The threshold under which each ``score`` distance counts as reached (``{}`` if unknown);
        the oracle planner divides distances by them to add them up."""
        return {}

    def object_moved(self, first_state, last_state) -> bool:
        """Whether a trajectory changed the manipulated object (a data-quality statistic only)."""
        return False

    # ---------------------------------------------------------------- helpers
    def _state_array(self, state) -> np.ndarray:
        """``state`` as float64 (state_dim,), refusing other shapes; for ``set_state``."""
        s = to_numpy(state)
        if s.shape != (self.state_dim,):
            raise ValueError(f"{type(self).__name__} state must have shape ({self.state_dim},), got {s.shape}")
        return s

    def _reset_random(self) -> None:
        """Enter a random start state; override where starts differ from :meth:`sample_state`."""
        self.set_state(self.sample_state(self._rng))

    def _observation(self) -> dict[str, torch.Tensor]:
        state = self.get_state()  # (s,) float32
        return {
            # a copy: renderers may return read-only views (PIL) or reuse their buffer
            "pixels": torch.from_numpy(self.render().copy()),  # (S, S, 3) uint8
            "proprio": torch.from_numpy(self._proprio(state)),  # (p,) float32
            "state": torch.from_numpy(state),
        }

    # ----------------------------------------------------------------- TorchRL
    def _reset(self, tensordict: TensorDictBase | None = None, set_state: bool = False, **kwargs) -> TensorDictBase:
        if tensordict is not None and "state" in tensordict.keys():
            self.set_state(tensordict.get("state"))
        elif set_state:
            raise ValueError("reset(..., set_state=True) needs a 'state' entry in the tensordict")
        else:
            self._reset_random()
        out = self._observation()
        out["done"] = torch.zeros(1, dtype=torch.bool)
        out["terminated"] = torch.zeros(1, dtype=torch.bool)
        return TensorDict(out, batch_size=[])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64).reshape(self.action_dim)
        self._apply_action(np.clip(action, -self.action_max, self.action_max))
        out = self._observation()
        out["reward"] = torch.zeros(1, dtype=torch.float32)
        out["done"] = torch.zeros(1, dtype=torch.bool)
        out["terminated"] = torch.zeros(1, dtype=torch.bool)
        return TensorDict(out, batch_size=[])

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
