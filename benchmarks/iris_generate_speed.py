"""Seconds per imagined step of the IRIS-style model: one next frame, K tokens one at a time, for a
planner's batch of candidates.

Three ways of computing the same tokens (tests/test_iris.py checks they agree):

* ``shared_history``: the default path when the rows' histories repeat, as at the first step of
  every planner rollout, where all candidates of one episode start from the same observed frames
  and differ only in their first action. The history is computed once per episode, then each
  candidate's action and tokens over preallocated key/value caches.
* ``distinct_histories``: the default path at later rollout steps, where every candidate has its
  own imagined frames. Every row's history is computed, then the tokens over the caches.
* ``no_cache``: the whole sequence recomputed for every token (``use_cache=False``).

Prints one JSON object per line, the summary last. Defaults: the quick preset's IRIS
(recipes/conf/model/iris.yaml), history 3, 10 episodes x 96 candidates (eval.parallel x
planner.num_candidates at quick), random weights.

    python benchmarks/iris_generate_speed.py
    python benchmarks/iris_generate_speed.py --history 1 --threads 1     # Wall's history
"""
from __future__ import annotations

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

from dinowm_rl.models.iris import IrisWorldModel  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--candidates", type=int, default=96)
    p.add_argument("--history", type=int, default=3)
    p.add_argument("--grid", type=int, default=4)
    p.add_argument("--codes", type=int, default=512)
    p.add_argument("--dim", type=int, default=128)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--action-dim", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--skip-no-cache", action="store_true", help="the slowest way; skip it for big batches")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    return p


def _seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


@torch.no_grad()
def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = IrisWorldModel(frame_size=64, action_dim=args.action_dim, history=args.history, grid=args.grid,
                           codes=args.codes, dim=args.dim, depth=args.depth, heads=args.heads).eval()
    e, n, h, k = args.episodes, args.candidates, args.history, args.grid ** 2
    g = torch.Generator().manual_seed(0)
    shared_tokens = torch.randint(0, args.codes, (e, h, k), generator=g).repeat_interleave(n, 0)
    shared_actions = torch.randn(e, h, args.action_dim, generator=g).repeat_interleave(n, 0)
    shared_actions[:, -1] = torch.randn(e * n, args.action_dim, generator=g)
    distinct_tokens = torch.randint(0, args.codes, (e * n, h, k), generator=g)
    cases = {"shared_history": lambda: model.generate(shared_tokens, shared_actions),
             "distinct_histories": lambda: model.generate(distinct_tokens, shared_actions)}
    if not args.skip_no_cache:
        cases["no_cache"] = lambda: model.generate(distinct_tokens, shared_actions, use_cache=False)
    seconds = {}
    for name, fn in cases.items():
        seconds[name] = _seconds(fn, args.repeats)
        print(json.dumps({"case": name, "seconds_per_step": seconds[name]}))
    summary = {"model": "iris", "rows": e * n, "episodes": e, "candidates": n, "history": h, "tokens_per_frame": k,
               "threads": torch.get_num_threads(), "seconds_per_step": seconds,
               "shared_history_speedup": seconds["distinct_histories"] / seconds["shared_history"]}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
