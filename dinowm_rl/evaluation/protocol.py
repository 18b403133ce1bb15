"""The evaluation protocol: which start/goal pairs, how many steps, how success is judged.

* Goals come from one of two sources (``env.goal_source``):
  - ``replay``: a start row of a validation episode is drawn uniformly, the dataset's own
    actions are replayed from its state for ``goal_offset`` env steps (25 = frameskip 5 x
    horizon 5 for PushT), and the state and image reached are the goal. Replaying guarantees
    the goal is reachable in this simulator.
  - ``random``: start and goal states are drawn by ``env.sample_episode``: independently (the
    paper's protocol for PointMaze and Reacher) unless the env constrains the pair (Wall: different
    rooms; Granular: particles gathered in a square; Rope: the start shifted or rotated).
  - ``explore``: the start is drawn by ``env.sample_episode`` and the env's own explorer runs
    ``goal_offset`` env steps from it; where it gets is the goal (reachable, and needs no dataset:
    PushObj's unseen shapes).
  The evaluation env is built with ``env.eval_options`` on top of the training options, so held-out
  layouts, shapes or particle counts appear only there.
* Each episode gets a fixed budget of ``budget`` env steps, executed as action tokens of
  ``frameskip`` raw actions; planning never stops early and never sees simulator success.
* Success is judged once, by ``env.score(goal_state, final_state)``, after the budget.
* The same start/goal pairs are run with random action tokens as a baseline.
All draws come from ``eval.seed`` (not the data seed): the same seed gives the same episodes,
and presets are tuned on episodes of another ``eval.seed`` than the one they report.
"""
from __future__ import annotations

import hashlib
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

    @property
    def key(self) -> str:
        """What the episode is, whatever its index: a hash of its start and goal states (rounded to
        1e-5, so float noise between machines does not split one episode in two). Results files give
        it per row as ``episode_key``, so two runs are paired only over episodes they truly share: the
        same ``eval.seed`` on another dataset draws other states under the same indices.

        Examples:
            >>> ep = EvalEpisode(0, -1, -1, np.zeros(2), np.ones(2), np.zeros((1, 1, 3), np.uint8), np.zeros(0))
            >>> ep.key == EvalEpisode(7, 3, 9, np.zeros(2), np.ones(2) + 1e-9, ep.goal_pixels, ep.goal_proprio).key
            True
            >>> ep.key == EvalEpisode(0, -1, -1, np.ones(2), np.zeros(2), ep.goal_pixels, ep.goal_proprio).key
            False
        """
        digest = hashlib.sha1()
        for state in (self.start_state, self.goal_state):
            rounded = np.round(np.asarray(state, np.float64), 5) + 0.0  # + 0.0: -0.0 and 0.0 hash alike
            digest.update(np.int64(rounded.size).tobytes() + rounded.tobytes())
        return digest.hexdigest()[:16]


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


def _episode(index: int, env, start_state, goal_td: TensorDict) -> EvalEpisode:
    """An :class:`EvalEpisode` whose goal is the observation ``goal_td`` of ``env``."""
    return EvalEpisode(index, -1, -1, np.asarray(start_state, np.float64), goal_td["state"].numpy().astype(np.float64),
                       goal_td["pixels"].numpy().copy(), goal_td["proprio"].numpy().copy())


def random_goal_episodes(env, n_episodes: int, seed: int) -> list[EvalEpisode]:
    """``n_episodes`` start/goal pairs drawn by ``env.sample_episode`` (independent states unless the
    env constrains the pair, e.g. Wall's start and goal in different rooms)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n_episodes):
        start_state, goal_state = env.sample_episode(rng)
        episodes.append(_episode(i, env, start_state, reset_to(env, goal_state)))
    return episodes


def explored_goal_episodes(env, n_episodes: int, seed: int, goal_offset: int) -> list[EvalEpisode]:
    """``n_episodes`` pairs whose goal is where the env's explorer gets in ``goal_offset`` steps from a
    ``sample_episode`` start: reachable goals without a dataset (e.g. PushObj's unseen shapes)."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n_episodes):
        start_state, _ = env.sample_episode(rng)
        explorer = env.make_explorer(int(rng.integers(2**31)))
        rollout = env.rollout(goal_offset, explorer, auto_reset=False, tensordict=reset_to(env, start_state),
                              break_when_any_done=False)
        episodes.append(_episode(i, env, start_state, rollout[-1]["next"]))
    return episodes


GOAL_SOURCES = ("replay", "random", "explore")


def draw_eval_episodes(goal_source: str, env, n_episodes: int, seed: int, dataset: TrajectoryDataset | None = None,
                       val_episodes: torch.Tensor | None = None, goal_offset: int = 25) -> list[EvalEpisode]:
    """The evaluation episodes of ``goal_source`` (``replay``, ``random`` or ``explore``, see module doc)."""
    if goal_source == "replay":
        return sample_eval_episodes(dataset, val_episodes, env, n_episodes, goal_offset, seed)
    if goal_source == "random":
        return random_goal_episodes(env, n_episodes, seed)
    if goal_source == "explore":
        return explored_goal_episodes(env, n_episodes, seed, goal_offset)
    raise ValueError(f"env.goal_source must be one of {GOAL_SOURCES}, got {goal_source!r}")
