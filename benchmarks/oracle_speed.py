"""Oracle roll-out speed: candidate tokens per second in the real simulator, by process count.

The oracles score every CEM candidate by setting the true state on an env copy and running its
raw actions (:class:`~dinowm_rl.envs.rollouts.RolloutPool`). This times one planning batch of
``--candidates`` x ``--horizon`` tokens (``--frameskip`` raw actions each) from random states,
after a warm-up batch (worker start-up excluded), for each ``--workers`` count, and for the same
split over threads (``threads``: what the oracle used before processes) for comparison. The
final states of every mode are compared (``same_states``).

    python benchmarks/oracle_speed.py --env pusht --workers 1 2

Prints one line per run, then one JSON object on the last line.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from dinowm_rl.envs import ENVS, make_env  # noqa: E402
from dinowm_rl.envs.rollouts import RolloutPool, roll_out  # noqa: E402


def batch(env, n: int, horizon: int, frameskip: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random start states and ``n`` random raw action sequences ``(n, horizon, frameskip, a)``."""
    rng = np.random.default_rng(seed)
    starts = np.stack([env.sample_state(rng) for _ in range(n)]).astype(np.float64)
    tokens = rng.uniform(-env.action_max, env.action_max, (n, horizon, frameskip, env.action_dim))
    return starts, tokens


def timed(fn, repeats: int) -> tuple[float, np.ndarray]:
    fn()  # warm-up: worker start-up, first-touch allocations
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    return (time.perf_counter() - t0) / repeats, out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="pusht", help=f"registry name, from {ENVS.names()}")
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--candidates", type=int, default=96)
    parser.add_argument("--horizon", type=int, default=3)
    parser.add_argument("--frameskip", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    factory = partial(make_env, args.env, render_size=8)
    env = factory()
    starts, tokens = batch(env, args.candidates, args.horizon, args.frameskip, seed=0)
    tokens_per_batch = args.candidates * args.horizon
    runs, finals = [], {}
    for workers in args.workers:
        with RolloutPool(factory, workers) as pool:
            seconds, states = timed(lambda: pool.states(starts, tokens), args.repeats)
        finals[f"processes_{workers}"] = states
        runs.append({"mode": "processes", "workers": workers, "seconds_per_batch": round(seconds, 4),
                     "tokens_per_s": round(tokens_per_batch / seconds, 1)})
        print(json.dumps(runs[-1]), flush=True)
    for workers in [w for w in args.workers if w > 1]:
        copies = [factory() for _ in range(workers)]
        chunks = np.array_split(np.arange(len(tokens)), workers)
        with ThreadPoolExecutor(workers) as threads:
            def split():
                parts = threads.map(lambda ec: roll_out(ec[0], starts[ec[1]], tokens[ec[1]]), zip(copies, chunks))
                return np.concatenate(list(parts))
            seconds, states = timed(split, args.repeats)
        finals[f"threads_{workers}"] = states
        runs.append({"mode": "threads", "workers": workers, "seconds_per_batch": round(seconds, 4),
                     "tokens_per_s": round(tokens_per_batch / seconds, 1)})
        print(json.dumps(runs[-1]), flush=True)
    reference = next(iter(finals.values()))
    result = {"benchmark": "oracle_speed", "env": args.env, "cpu_count": os.cpu_count(),
              "candidates": args.candidates, "horizon": args.horizon, "frameskip": args.frameskip,
              "tokens_per_batch": tokens_per_batch, "runs": runs,
              "same_states": all(np.array_equal(reference, s) for s in finals.values())}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
