"""Offline-data generation speed: frames/s per env with 1 and more collecting processes.

Each run generates a fresh dataset (``n_episodes`` x ``steps`` with the env's scripted explorer,
frames rendered at ``--render-size``) into a temporary folder through the library's own
``generate_dataset``, and reports frames per second of wall time (process start-up included, as a
user sees it). The datasets of every worker count are compared: the same seed must give the same
bytes whatever the count (``same_dataset_across_workers``).

    python benchmarks/generate_speed.py --envs pusht wall pointmaze --workers 1 2

Prints one line per run, then one JSON object on the last line.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from dinowm_rl.data import DatasetSpec, generate_dataset  # noqa: E402
from dinowm_rl.envs import ENVS  # noqa: E402
from dinowm_rl.errors import MissingDependencyError  # noqa: E402


def measure(env: str, workers: int, n_episodes: int, steps: int, render_size: int, root: Path) -> dict:
    spec = DatasetSpec(env=env, n_episodes=n_episodes, steps=steps, seed=0, render_size=render_size)
    t0 = time.perf_counter()
    dataset = generate_dataset(spec, root / f"{env}-{workers}", progress=False, workers=workers)
    seconds = time.perf_counter() - t0
    frames = len(dataset)
    return {"env": env, "workers": workers, "frames": frames, "seconds": round(seconds, 3),
            "frames_per_s": round(frames / seconds, 1), "digest": dataset.fingerprint()}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["pusht"], help=f"registry names, from {ENVS.names()}")
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--render-size", type=int, default=64)
    args = parser.parse_args(argv)
    runs, skipped = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for env in args.envs:
            for workers in args.workers:
                try:
                    run = measure(env, workers, args.episodes, args.steps, args.render_size, Path(tmp))
                except MissingDependencyError as err:
                    skipped[env] = str(err)
                    break
                runs.append(run)
                print(json.dumps(run), flush=True)
    same = {env: len({r["digest"] for r in runs if r["env"] == env}) == 1 for env in {r["env"] for r in runs}}
    result = {"benchmark": "generate_speed", "cpu_count": os.cpu_count(), "render_size": args.render_size,
              "episodes": args.episodes, "steps": args.steps, "runs": runs,
              "same_dataset_across_workers": same, "skipped": skipped}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
