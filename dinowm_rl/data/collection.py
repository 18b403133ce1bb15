"""Collecting trajectories from a :class:`~dinowm_rl.envs.base.GoalEnv` in the dataset's row layout."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase


def collect_episode(env, policy, steps: int, start: TensorDictBase | None = None) -> TensorDict:
    """Roll ``policy`` in ``env`` for ``steps`` actions; returns ``steps + 1`` rows, one per frame.

    Row ``t`` holds frame ``t`` (``pixels``, ``proprio``, ``state``) and the ``action`` taken there;
    the last frame has no action, so its row's action is zero padding. ``step`` counts frames.

    Args:
        env: a :class:`~dinowm_rl.envs.base.GoalEnv` (unbatched).
        policy: a TensorDict policy writing ``action``, e.g. ``env.make_explorer(seed)``.
        steps: actions per episode, >= 1.
        start: optional reset tensordict, e.g. ``TensorDict({"state": s}, [])`` to start at ``s``;
            by default the env draws a random start from its own seeded generator.

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> env = make_env("point", render_size=28, seed=0)
        >>> episode = collect_episode(env, env.make_explorer(seed=0), steps=4)
        >>> episode.batch_size, episode["pixels"].shape, episode["step"].tolist()
        (torch.Size([5]), torch.Size([5, 28, 28, 3]), [0, 1, 2, 3, 4])
        >>> episode["action"][-1]
        tensor([0., 0.])
    """
    if steps < 1:
        raise ValueError(f"an episode needs at least one action, got steps={steps}")
    if start is not None:
        start = env.reset(start)
    rollout = env.rollout(
        steps, policy, auto_reset=start is None, tensordict=start, break_when_any_done=False, return_contiguous=True
    )  # (steps,) rows: frame t under the root, frame t + 1 under "next"

    def frames(key: str) -> torch.Tensor:  # (steps + 1, ...)
        return torch.cat([rollout[key], rollout["next", key][-1:]])

    actions = rollout["action"]  # (steps, a)
    n = steps + 1
    return TensorDict(
        {
            "step": torch.arange(n),
            "pixels": frames("pixels"),  # (n, S, S, 3) uint8
            "action": torch.cat([actions, torch.zeros_like(actions[:1])]),  # (n, a), last row padding
            "proprio": frames("proprio"),  # (n, p)
            "state": frames("state"),  # (n, s)
        },
        batch_size=[n],
    )
