"""Environment registry: every environment of the paper is one entry here, chosen by `env.name`."""
from __future__ import annotations

from typing import Any

from dinowm_rl.registry import Registry

#: name -> a ``torchrl.envs.EnvBase`` subclass following the goal-reaching protocol below.
#:
#: An entry class must provide
#:   * class attributes ``action_dim``, ``proprio_dim``, ``state_dim`` (ints);
#:   * ``__init__(self, render_size: int = 224, seed: int | None = None, **options)``;
#:   * keys: observation ``pixels`` (uint8, (S, S, 3)), ``proprio`` (float32), ``state`` (float32),
#:     action ``action`` (float32, (action_dim,), raw env units); ``reset`` accepts an optional
#:     ``state`` entry in the input tensordict and then starts from that exact state;
#:   * ``get_state() -> np.ndarray`` and ``set_state(state)``;
#:   * ``eval_state(goal_state, state) -> dict`` (static): ``success`` (bool) plus named distances;
#:   * ``make_explorer(rng: np.random.Generator)`` (classmethod): a scripted data-collection policy,
#:     a callable ``explorer(env) -> np.ndarray (action_dim,)`` with its own state per trajectory.
ENVS: Registry[type] = Registry("env")


def make_env(name: str, **options: Any):
    """Build the environment registered as ``name``.

    Examples:
        >>> env = make_env("pusht", render_size=64)
        >>> env.reset()["pixels"].shape
        torch.Size([64, 64, 3])
    """
    return ENVS.get(name)(**options)
