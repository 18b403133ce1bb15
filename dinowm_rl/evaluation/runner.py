"""Runs the protocol: the planner and the random baseline on the same episodes, then scores them."""
from __future__ import annotations

import logging
import time

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from dinowm_rl.evaluation.closed_loop import MPCController
from dinowm_rl.evaluation.protocol import EvalEpisode
from dinowm_rl.evaluation.stats import wilson_interval
from dinowm_rl.train.distributed import World

log = logging.getLogger(__name__)


def run_protocol(mpc: MPCController, make_envs, scorer, episodes: list[EvalEpisode], budget_tokens: int, policy,
                 parallel: int, seed: int, record: int = 0, desc: str = "plan", actions_per_plan: int = 1,
                 progress: bool = True, imagine: bool = False, world: World | None = None) -> dict:
    """Run ``policy`` on every episode; return per-episode scores and recorded frames.

    ``make_envs(n)`` builds a batch of ``n`` real envs (a TorchRL ``SerialEnv`` or ``ParallelEnv``);
    ``scorer`` is one env whose ``score`` judges success. ``record`` episodes (the first ones)
    keep every frame for the video (and, with ``imagine``, the model's prediction of every token).
    Under torchrun (``world`` of several ranks) rank ``r`` plans the batches ``r, r + N, ...``,
    each seeded as in one process, and every rank returns all ranks' episodes in episode order:
    the same scores as one process.
    """
    world = world if world is not None else World()
    scores, frames, imagined = [], [], []
    batches: dict[int, object] = {}  # one batch of real envs per chunk size
    t0 = time.time()
    starts_owned = world.shard(torch.arange(0, len(episodes), parallel)).tolist()
    for start in tqdm(starts_owned, desc=desc, unit="batch", disable=not progress):
        chunk = episodes[start : start + parallel]
        torch.manual_seed(seed * 7919 + start)  # planner sampling is reproducible per batch
        if len(chunk) not in batches:
            batches[len(chunk)] = make_envs(len(chunk))
        envs = batches[len(chunk)]
        goal, starts = episode_goals(chunk), episode_starts(chunk)
        rollout = mpc.run(envs, starts, goal, budget_tokens, policy, record=start < record,
                          actions_per_plan=actions_per_plan, imagine=imagine)
        for i, (ep, final) in enumerate(zip(chunk, rollout.final_states)):
            verdict = scorer.score(ep.goal_state, final)
            row = {"episode": ep.index, "episode_key": ep.key, "source_episode": ep.source_episode,
                   "start_row": ep.start_row,
                   **{k: (bool(v) if k == "success" else float(v)) for k, v in verdict.items()}}
            if rollout.final_latent_distance:
                row["final_latent_distance"] = rollout.final_latent_distance[i]
            scores.append(row)
            if rollout.frames and ep.index < record:
                frames.append((ep.index, rollout.frames[i]))
                if rollout.imagined:
                    imagined.append((ep.index, rollout.imagined[i]))
    for envs in batches.values():
        envs.close()
    scores, frames, imagined = _gathered(world, scores, frames, imagined)
    elapsed = time.time() - t0
    return {**summarize(scores), "episodes": scores, "frames": [f for _, f in frames],
            "imagined": [m for _, m in imagined], "seconds": elapsed}


def _gathered(world: World, *lists: list) -> tuple[list, ...]:
    """Each list merged over ranks (unchanged in one process), in episode order: score rows by
    their ``episode``, ``(episode, item)`` pairs by their first element."""
    if not world.distributed:
        return lists
    parts = world.gather(lists)
    merged = []
    for i, first in enumerate(lists):
        rows = [row for part in parts for row in part[i]]
        merged.append(sorted(rows, key=lambda r: r["episode"] if isinstance(r, dict) else r[0]))
    return tuple(merged)


def episode_goals(chunk: list[EvalEpisode]) -> TensorDict:
    """The goals of a batch of episodes ``(E,)``: ``pixels``, ``proprio`` and the true ``state``
    (which only a simulator-state model env, the oracle, reads)."""
    return TensorDict({"pixels": torch.as_tensor(np.stack([ep.goal_pixels for ep in chunk])),
                       "proprio": torch.as_tensor(np.stack([ep.goal_proprio for ep in chunk])),
                       "state": torch.as_tensor(np.stack([ep.goal_state for ep in chunk])).float()},
                      batch_size=[len(chunk)])


def episode_starts(chunk: list[EvalEpisode]) -> torch.Tensor:
    """The start states ``(E, state_dim)`` of a batch of episodes."""
    return torch.as_tensor(np.stack([ep.start_state for ep in chunk]))


def run_oracle_protocol(make_env, scorer, episodes: list[EvalEpisode], budget_tokens: int, frameskip: int,
                        config, progress: bool = True, world: World | None = None) -> dict:
    """The ORACLE row (uses simulator state): CEM planned in the real simulator
    (:func:`~dinowm_rl.planners.oracle.run_oracle_episode`) on the same episodes and budget,
    scored by ``scorer`` as every other row. An upper bound on what a perfect world model could
    reach with this search, never a result of the method. Every episode's search is seeded
    alike, so under torchrun each rank takes every ``N``-th episode and the rows are the same."""
    from dinowm_rl.envs.rollouts import RolloutPool
    from dinowm_rl.planners.oracle import run_oracle_episode

    world = world if world is not None else World()
    scores = []
    t0 = time.time()
    mine = [episodes[i] for i in world.shard(torch.arange(len(episodes))).tolist()]
    with RolloutPool(make_env, config.pool) as rollout_pool:  # worker processes start once for every episode
        for ep in tqdm(mine, desc="oracle (simulator state)", unit="ep", disable=not progress):
            final = run_oracle_episode(make_env, ep.start_state, ep.goal_state, budget_tokens, frameskip, config,
                                       rollout_pool=rollout_pool)
            verdict = scorer.score(ep.goal_state, final)
            scores.append({"episode": ep.index, "episode_key": ep.key,
                           **{k: (bool(v) if k == "success" else float(v)) for k, v in verdict.items()}})
    (scores,) = _gathered(world, scores)
    return {**summarize(scores), "episodes": scores, "seconds": time.time() - t0,
            "uses_simulator_state": True}


def summarize(scores: list[dict]) -> dict:
    """Success rate with its Wilson 95 % interval, plus mean/median of every distance the env reports."""
    if not scores:
        return {"success_rate": float("nan")}
    successes = int(sum(bool(s["success"]) for s in scores))
    out = {"success_rate": successes / len(scores), "success_rate_ci95": list(wilson_interval(successes, len(scores)))}
    for key in scores[0]:
        if key.endswith("_dist") or key.endswith("_distance"):
            values = [s[key] for s in scores]
            out[f"mean_{key}"], out[f"median_{key}"] = float(np.mean(values)), float(np.median(values))
    return out


def score_start_states(episodes: list[EvalEpisode], env) -> dict:
    """How far each start already is from its goal (the "do nothing" reference), scored by ``env``."""
    rows = [{k: (bool(v) if k == "success" else float(v)) for k, v in env.score(ep.goal_state, ep.start_state).items()}
            for ep in episodes]
    return summarize(rows)
