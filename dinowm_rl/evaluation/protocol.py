"""The evaluation protocol: which start/goal pairs, how many steps, how success is judged.

* Goals come from one of two sources (``env.goal_source``):
  - ``replay``: a start row of a validation episode is drawn uniformly, the dataset's own
    actions are replayed from its state for ``goal_offset`` env steps (25 = frameskip 5 x
    horizon 5 for PushT), and the state and image reached are the goal. Replaying guarantees
    the goal is reachable in this simulator.
  - ``random``: start and goal states are drawn independently by ``env.sample_state`` (the
    paper's protocol for PointMaze, Wall and Reacher).
* Each episode gets a fixed budget of ``budget`` env steps, executed as action tokens of
  ``frameskip`` raw actions; planning never stops early and never sees simulator success.
* Success is judged once, by ``env.score(goal_state, final_state)``, after the budget.
* The same start/goal pairs are run with random action tokens as a baseline.
All draws come from ``eval.seed`` (not the data seed): the same seed gives the same episodes,
and presets are tuned on episodes of another ``eval.seed`` than the one they report.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from dinowm_rl.data.dataset import TrajectoryDataset


@dataclass
class EvalEpisode:
    """One start/goal pair; states are the env's full state vectors."""

    index: int
    source_episode: int  # validation episode the goal was replayed from (-1: random goals)
    start_row: int  # dataset row of the start (-1: random goals)
    start_state: np.ndarray  # (state_dim,)
    goal_state: np.ndarray  # (state_dim,)
    goal_pixels: np.ndarray  # (S, S, 3) uint8
    goal_proprio: np.ndarray  # (proprio_dim,)


def reset_to(env, state: np.ndarray) -> TensorDict:
    """Reset a registry env to an exact state through its TorchRL interface."""
    return env.reset(TensorDict({"state": torch.as_tensor(state, dtype=torch.float32)}, batch_size=[]))


def sample_eval_episodes(
    dataset: TrajectoryDataset, val_episodes: torch.Tensor, env, n_episodes: int, goal_offset: int, seed: int
) -> list[EvalEpisode]:
    """Draw ``n_episodes`` start/goal pairs from validation episodes (see module doc)."""
    if len(val_episodes) == 0:
        raise ValueError("no validation episodes to draw evaluation goals from; raise `data.val_fraction`.")
    last_start = dataset.episode_len - 1 - goal_offset  # goal frame must exist in the episode
    if last_start < 0:
        raise ValueError(
            f"episodes have {dataset.episode_len} frames, fewer than env.goal_offset={goal_offset} + 1; "
            f"lower the offset or generate longer episodes."
        )
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n_episodes):
        ep = int(val_episodes[rng.integers(len(val_episodes))])
        row = int(dataset.episode_starts[ep]) + int(rng.integers(last_start + 1))
        start_state = dataset.states[row].numpy().astype(np.float64)
        td = reset_to(env, start_state)
        for action in dataset.actions[row : row + goal_offset]:
            td = env.step(td.set("action", action.clone()))["next"]
        episodes.append(
            EvalEpisode(i, ep, row, start_state, td["state"].numpy().astype(np.float64),
                        td["pixels"].numpy().copy(), td["proprio"].numpy().copy())
        )
    return episodes


def random_goal_episodes(env, n_episodes: int, seed: int) -> list[EvalEpisode]:
    """``n_episodes`` pairs of independently drawn start and goal states (``env.sample_state``)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n_episodes):
        start_state, goal_state = env.sample_state(rng), env.sample_state(rng)
        td = reset_to(env, goal_state)
        episodes.append(EvalEpisode(i, -1, -1, np.asarray(start_state, np.float64), td["state"].numpy().astype(np.float64),
                                    td["pixels"].numpy().copy(), td["proprio"].numpy().copy()))
    return episodes


def draw_eval_episodes(goal_source: str, env, n_episodes: int, seed: int, dataset: TrajectoryDataset | None = None,
                       val_episodes: torch.Tensor | None = None, goal_offset: int = 25) -> list[EvalEpisode]:
    """The evaluation episodes of ``goal_source`` (``replay`` or ``random``, see module doc)."""
    if goal_source == "replay":
        return sample_eval_episodes(dataset, val_episodes, env, n_episodes, goal_offset, seed)
    if goal_source == "random":
        return random_goal_episodes(env, n_episodes, seed)
    raise ValueError(f"env.goal_source must be 'replay' or 'random', got {goal_source!r}")
