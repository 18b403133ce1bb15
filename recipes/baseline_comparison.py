"""World models compared across envs: the paper's Table 1 layout (rows: models, columns: envs).

    python recipes/baseline_comparison.py                                  # all four models on pusht, quick
    python recipes/baseline_comparison.py --models dinowm,dreamerv3 --envs pusht,wall,pointmaze
    python recipes/baseline_comparison.py --envs wall preset=paper         # GPU sizes
    python recipes/baseline_comparison.py --envs pusht,wall --finished-only  # the table so far, running nothing

Every (model, env) cell is a normal run of the main recipe (``recipes/dinowm.py`` ``run()``) with
``model=<name> env=<env>`` and nothing else changed: the same dataset per env (``data.dir``,
generated once and shared by the models), planner, episodes (``eval.seed``) and budget; each
model is sized by ``model_preset/<model>_<preset>.yaml``. Cells live in ``<out_dir>/<env>/<model>/``;
a finished cell (its ``cell.json`` records the same config and checkpoint) is read back, and one
whose checkpoint has the same training settings is re-planned, not retrained, so a table that
stopped resumes at its first unfinished cell (:mod:`dinowm_rl.evaluation.cells`). Below the models the table has the
random-action row, the do-nothing row and the oracle row (CEM in the simulator, simulator state:
an upper bound), measured once per env with the first model. Each figure is the success rate
(chamfer distance for the particle and rope envs) with its episode count; wall times per cell, and
the epochs each model trained (read from its checkpoints: quick gives DreamerV3 and IRIS fewer).
Writes ``baseline_comparison.md``, ``.csv`` and ``.json`` in ``out_dir`` (default
``runs/baselines-${preset.name}-seed${seed}``).

``--finished-only`` runs nothing and writes the table of the cells earlier runs finished, ``-``
for the others: several runs (one per env, say, on as many machines or cores) fill one
``out_dir``, and this writes their common table. An unknown model name is refused naming the
registered ones (dinowm, dreamerv3, iris, tdmpc2).
"""
from __future__ import annotations

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()

import argparse  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dinowm import check_overrides  # noqa: E402
from dinowm import run as run_recipe  # noqa: E402
from encoder_ablation import compose_config  # noqa: E402

from dinowm_rl.config import validate_config  # noqa: E402
from dinowm_rl.data.atomic import check_replaceable, mark_owned  # noqa: E402
from dinowm_rl.errors import DinoWMError  # noqa: E402
from dinowm_rl.evaluation.cells import finished_results, result_config, run_cell  # noqa: E402
from dinowm_rl.evaluation.tables import Column, write_tables  # noqa: E402
from dinowm_rl.models.dinowm import DINOWM_ONLY_OVERRIDES  # noqa: E402
from dinowm_rl.models.registry import MODELS  # noqa: E402
from dinowm_rl.train import load_checkpoint  # noqa: E402

log = logging.getLogger("baseline_comparison")
KIND = "baseline_comparison"
DEFAULT_OUT = "runs/baselines-${preset.name}-seed${seed}"


def headline(results: dict) -> float:
    """The env's figure: success rate, or the mean chamfer distance for the chamfer envs."""
    return results["chamfer_distance"] if results["metric"] == "chamfer" else results["success_rate"]


def trained_epochs(results: dict) -> int:
    """Epochs in the training log of the checkpoint a cell planned with: results.json's
    ``sizes.trained_epochs``, or the checkpoint itself for results written before it was recorded."""
    epochs = results["sizes"].get("trained_epochs")
    if epochs is None:
        epochs = len(load_checkpoint(Path(results["checkpoint"]), mmap=True).get("epoch_log") or [])
    return epochs


def run(models: list[str], envs: list[str], overrides: list[str] = (), finished_only: bool = False) -> list[dict]:
    """Run every (model, env) cell; returns the table rows (also written to out_dir).

    ``finished_only``: run nothing; the table of the cells an earlier run finished, with ``-``
    for the others (a table built by several runs at once, or one still running)."""
    for name in models:
        MODELS.get(name)  # an unknown model fails here, naming the registered ones
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    overrides = list(overrides)
    if not any(o.startswith("out_dir=") for o in overrides):
        overrides.append("out_dir=" + DEFAULT_OUT)
    settings = validate_config(compose_config(overrides))
    out = Path(settings.out_dir)

    def cell_overrides(model: str, env: str) -> list[str]:
        own = [o for o in overrides if not (model != "dinowm" and o.startswith(DINOWM_ONLY_OVERRIDES))]
        data_dir = [o for o in overrides if o.startswith("data.dir=")]
        data = [f"{data_dir[-1]}-{env}"] if data_dir else []
        return [*own, f"model={model}", f"env={env}", *data, f"out_dir={out / env / model}"]

    cells = [(m, e) for e in envs for m in models]
    for model, env in cells:  # every cell's config is valid before the first one trains
        validate_config(compose_config(cell_overrides(model, env)))
    check_replaceable(out, KIND, "out_dir")
    out.mkdir(parents=True, exist_ok=True)
    mark_owned(out, KIND)
    by_env: dict[str, dict] = {e: {} for e in envs}
    for i, (model, env) in enumerate(cells):
        row = cell_overrides(model, env)
        cell_out = out / env / model
        first = model == models[0]
        if not first:  # random, do-nothing and oracle rows do not depend on the model
            row += ["eval.oracle=false", "eval.random_baseline=false"]
        if finished_only:
            # a cell another call ran first also computed the reference rows: its model's figures are the same
            configs = [row] if first else [row, cell_overrides(model, env)]
            results = next(filter(None, (finished_results(cell_out, result_config(compose_config(c)))
                                         for c in configs)), None)
            log.info("cell %d/%d: model=%s env=%s: %s", i + 1, len(cells), model, env,
                     "finished" if results else "not finished, left out")
            if results:
                by_env[env][model] = results
            continue
        log.info("cell %d/%d: model=%s env=%s -> %s", i + 1, len(cells), model, env, cell_out)
        by_env[env][model] = run_cell(run_recipe, compose_config, row, cell_out)
    table = []
    for model in models:  # epochs from the checkpoints: model presets may train a baseline for fewer
        done = {env: by_env[env][model] for env in envs if model in by_env[env]}
        epochs = {trained_epochs(r) for r in done.values()}
        table.append({"row": model, "epochs": "/".join(str(e) for e in sorted(epochs)) or None,
                      **{env: headline(r) for env, r in done.items()},
                      **{f"{env}_wall_s": r["wall_time_s"] for env, r in done.items()}})
    first = models[0]
    for label, key in (("random actions", "random_"), ("do nothing", "do_nothing_"),
                       ("oracle (simulator state)", "oracle_")):
        cells_of = {}
        for env in envs:
            r = by_env[env].get(first)
            if r is not None:
                metric = "chamfer_distance" if r["metric"] == "chamfer" else "success_rate"
                cells_of[env] = r[f"{key}{metric}"]
        table.append({"row": label, **cells_of})
    n = {env: by_env[env][first]["n_episodes"] if first in by_env[env] else "-" for env in envs}
    columns = [Column("", "row"), Column("epochs", "epochs"),
               *(Column(f"{env} ({n[env]} eps)", env, "{:.2f}") for env in envs),
               *(Column(f"{env} wall s", f"{env}_wall_s", "{:.0f}") for env in envs)]
    ev = settings.eval
    head = (f"World models on the same data, planner ({settings.planner['name']}) and episodes (eval.seed={ev.seed}), "
            f"preset {settings.preset.name}. Success rate (chamfer distance for granular/rope, lower is better); the "
            f"oracle plans in the simulator with its state (an upper bound, not a method).\n\n")
    write_tables(out, "baseline_comparison", head, columns, table,
                 meta={"models": models, "envs": envs, "preset": settings.preset.name, "eval_seed": ev.seed,
                       "n_episodes": n, "cells": {env: {m: str(out / env / m) for m in models} for env in envs},
                       "finished": {env: sorted(by_env[env]) for env in envs}})
    log.info("baseline comparison written to %s", out / "baseline_comparison.md")
    return table


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     epilog="Other arguments are Hydra overrides of the main recipe's config.")
    parser.add_argument("--models", default="dinowm,dreamerv3,tdmpc2,iris", help="comma-separated MODELS names")
    parser.add_argument("--envs", default="pusht", help="comma-separated ENVS names")
    parser.add_argument("--finished-only", action="store_true",
                        help="run nothing: write the table of the cells earlier runs finished ('-' for the rest)")
    args, rest = parser.parse_known_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    check_overrides(rest)
    try:
        run([m for m in args.models.split(",") if m], [e for e in args.envs.split(",") if e], rest,
            finished_only=args.finished_only)
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv[1:])
