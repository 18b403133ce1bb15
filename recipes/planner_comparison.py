"""Planners compared on one trained world model: the paper's Table 8 layout, plus our planners.

    python recipes/planner_comparison.py                      # env=pusht, quick preset
    python recipes/planner_comparison.py env=point preset=quick

Trains (or reuses) the world model of the usual recipe in ``out_dir``, then evaluates every row
on the same episodes (``eval.seed``) and budget, and writes ``planner_comparison.md`` and
``planner_comparison.csv`` in ``out_dir``: success rate, seconds per plan, plans per episode and
planning FLOPs per episode (counted by ``dinowm_rl.evaluation.flops`` on the first episode, planned
once more apart from the timed run: every model call of the planner plus the encoding of each
observation and of the goal).
Rows: the paper's open-loop "CEM" and "GD" and its "MPC" (CEM replanning after every token),
then iCEM, MPPI and GD with MPC, then random actions, doing nothing, and the oracle (CEM in the
real simulator, which uses simulator state: an upper bound, not a result of the method).
Each planner's sizes are set here, at about the search budget of the configured CEM; its own
options are its defaults and, as with ``planner=NAME``, those that
``planner_env_preset/<planner>_<env>_<preset>.yaml`` sets where one exists. Every planner
row also gives its success minus the MPC CEM row's over the same episodes, paired by episode
(Newcombe's interval and McNemar's exact p, as ``recipes/compare_results.py``).
"""
from __future__ import annotations

import sys
from pathlib import Path

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()
    from dinowm_rl.command_line import check_overrides as check_command_line  # light: no torch yet

    check_command_line(Path(__file__).resolve().parent / "conf", sys.argv[1:])  # a typo is one line and exit 2 before the imports

import dataclasses  # noqa: E402
import logging  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dinowm import CONF, evaluate  # noqa: E402
from dinowm import run as run_recipe  # noqa: E402

from dinowm_rl import pipeline  # noqa: E402
from dinowm_rl.config import resolve_device, validate_config  # noqa: E402
from dinowm_rl.errors import DinoWMError  # noqa: E402
from dinowm_rl.evaluation.compare import pair_by_key, paired_summary  # noqa: E402
from dinowm_rl.evaluation.flops import count_flops  # noqa: E402
from dinowm_rl.evaluation.setup import prepare_evaluation  # noqa: E402
from dinowm_rl.evaluation.tables import Column, write_tables  # noqa: E402

log = logging.getLogger("planner_comparison")


def rows(cem: dict, env: str, preset: str) -> list[tuple[str, str, dict]]:
    """(row label, eval.mode, planner group) at about the configured CEM's search budget, each
    planner with the options ``planner=NAME`` gets on this ``env`` at this ``preset``
    (:func:`tuned_options`); other options are the planner's defaults."""
    defaults = {"horizon": 5, "num_candidates": 300, "top_k": 30, "optim_steps": 30}
    h, n, k, it = (cem.get(key, value) for key, value in defaults.items())
    sizes = dict(horizon=h, num_candidates=n, top_k=k, optim_steps=it)
    gd = dict(name="gd", horizon=h, restarts=max(2, n // 8), optim_steps=max(2, it * 2))  # ~n*it/4 rollouts + backward
    table = [
        ("CEM (open loop)", "open_loop", dict(name="cem_plan", **sizes)),
        ("GD (open loop)", "open_loop", gd),
        ("MPC (torchrl CEM)", "mpc", dict(name="cem", **sizes)),
        ("iCEM (MPC)", "mpc", dict(name="icem", **sizes)),
        ("MPPI (MPC)", "mpc", dict(name="mppi", **sizes)),  # top_k: weights CEM's elites, as planner=mppi at a preset
        ("GD (MPC)", "mpc", gd),
    ]
    return [(label, mode, {**planner, **tuned_options(planner["name"], env, preset)}) for label, mode, planner in table]


def tuned_options(planner: str, env: str, preset: str) -> dict:
    """The options ``planner_env_preset/<planner>_<env>_<preset>.yaml`` sets (what ``planner=NAME``
    gets there on top of its yaml), or none: the comparison's rows plan as the recipe would."""
    path = Path(CONF) / "planner_env_preset" / f"{planner}_{env}_{preset}.yaml"
    return dict(OmegaConf.to_container(OmegaConf.load(path)).get("planner", {})) if path.is_file() else {}


def run(cfg: DictConfig) -> list[dict]:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    settings = validate_config(cfg)
    device = resolve_device(settings.device)
    out = Path(settings.out_dir)
    if not pipeline.checkpoint_path(settings).exists():  # train once, with the recipe itself
        train_cfg = cfg.copy()
        OmegaConf.update(train_cfg, "stages", ["generate", "encode", "train"])
        run_recipe(train_cfg)
    encoder = pipeline.model_encoder(settings, device)  # None: the model learns its own from pixels
    dataset = pipeline.open_dataset(settings) if settings.env.goal_source == "replay" else None
    ev, fs = settings.eval, settings.env.frameskip
    batches = -(-ev.n_episodes // ev.parallel)  # planner calls plan `parallel` episodes at once
    table = []
    for label, mode, planner in rows(pipeline.planner_options(settings), settings.env.name, settings.preset.name):
        baselines = planner["name"] == "cem"  # random, do nothing and oracle once, beside the MPC row
        row_eval = dataclasses.replace(ev, mode=mode, video_episodes=0, random_baseline=baselines, oracle=baselines)
        row = dataclasses.replace(settings, planner=planner, eval=row_eval, stages=["evaluate"])
        pipeline.preflight(row)
        log.info("row %s: planner=%s eval.mode=%s", label, planner["name"], mode)
        r = evaluate(row, encoder, device, out, dataset)
        plans = 1 if mode == "open_loop" else -(-(ev.budget // fs) // ev.actions_per_plan)  # per episode
        table.append({"row": label, "planner": planner["name"], "mode": mode, "success_rate": r["success_rate"],
                      "seconds_per_plan": r["plan_seconds"] / (batches * plans), "plans_per_episode": plans,
                      "flops_per_episode": episode_flops(row, encoder, device, dataset),
                      "n_episodes": r["n_episodes"], "planner_options": planner,
                      "episodes": [{"episode_key": e["episode_key"], "success": e["success"]} for e in r["episodes"]]})
        if baselines:
            extra = [("random actions", r["random_success_rate"]), ("do nothing", r["do_nothing_success_rate"]),
                     ("oracle: CEM in the simulator (uses simulator state)", r["oracle_success_rate"])]
    add_paired_differences(table, reference="MPC (torchrl CEM)")
    for label, rate in extra:
        table.append({"row": label, "planner": "-", "mode": "mpc", "success_rate": rate, "seconds_per_plan": None,
                      "plans_per_episode": None, "flops_per_episode": None, "n_episodes": ev.n_episodes,
                      "planner_options": {}})
    write_planner_tables(out, table, settings)
    return table


def add_paired_differences(table: list[dict], reference: str) -> None:
    """Each planner row's success minus the ``reference`` row's over the same episodes, paired
    (Newcombe's interval, McNemar's exact test: :mod:`dinowm_rl.evaluation.compare`), as
    ``minus_reference`` and the ``versus_reference`` text of the Markdown table."""
    ref = next(r for r in table if r["row"] == reference)
    outcomes = lambda row: [(e["episode_key"], e["success"]) for e in row["episodes"]]  # noqa: E731
    for row in table:
        if row is ref:
            row["versus_reference"] = "reference"
            continue
        paired = paired_summary(pair_by_key(outcomes(ref), outcomes(row)))
        low, high = paired["ci95"]
        row["minus_reference"] = paired
        row["versus_reference"] = f"{paired['difference']:+.2f} [{low:+.2f}, {high:+.2f}], p {paired['mcnemar_p']:.2f}"


def episode_flops(row, encoder, device, dataset) -> int:
    """Planning FLOPs of the row's first episode, planned once more under the FLOP counter."""
    setup = prepare_evaluation(row, encoder, device, dataset)
    setup.episodes = setup.episodes[:1]
    return count_flops(lambda: setup.run(setup.planner, "count FLOPs", setup.planning_env))


COLUMNS = [Column("row", "row"), Column("success", "success_rate", "{:.2f}"),
           Column("seconds per plan", "seconds_per_plan", "{:.2f}"), Column("plans per episode", "plans_per_episode"),
           Column("GFLOP per episode", "gflops_per_episode", "{:.1f}"),
           Column("minus MPC CEM, paired [95 %], McNemar p", "versus_reference")]
CSV_KEYS = ["row", "planner", "mode", "success_rate", "seconds_per_plan", "plans_per_episode", "flops_per_episode",
            "n_episodes"]


def write_planner_tables(out: Path, table: list[dict], settings) -> None:
    """``planner_comparison.md`` / ``.csv`` / ``.json`` in ``out`` (each written whole, then renamed)."""
    head = f"Planners on {settings.env.name}, preset {settings.preset.name}, {settings.eval.n_episodes} episodes " \
           f"(eval.seed={settings.eval.seed}), budget {settings.eval.budget} env steps\n\n"
    for row in table:
        row["gflops_per_episode"] = row["flops_per_episode"] / 1e9 if row.get("flops_per_episode") else None
    paths = write_tables(out, "planner_comparison", head, COLUMNS, table, csv_keys=CSV_KEYS)
    log.info("planner comparison written to %s", paths["md"])


@hydra.main(config_path=CONF, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main()
