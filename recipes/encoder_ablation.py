"""Encoders compared on one env: the paper's Table 2 layout (rows: encoders), plus any others.

    python recipes/encoder_ablation.py env=pusht encoder.resolution=56   # quick: R3M, ResNet-18, DINO CLS, DINO patch
    python recipes/encoder_ablation.py env=point --encoders dinov2_vits14,resnet18,timm:vit_tiny_patch16_224
    python recipes/encoder_ablation.py env=pusht preset=paper     # GPU sizes, pre-trained weights (encoder.weights=hub)

Every listed encoder runs the main recipe (``recipes/dinowm.py`` ``run()``) with ``encoder=<name>``
and nothing else changed: the same dataset (``data.dir``, generated once; one latent cache per
encoder), training, planner, episodes (``eval.seed``) and budget. A name with its own
``recipes/conf/encoder/<name>.yaml`` takes that file; ``timm:<model>`` takes ``timm.yaml``; any
other registered name keeps the default (DINOv2) file and sets ``encoder.name``. Command-line
overrides apply to every row, after the preset (e.g. ``encoder.weights=random``). The quick
preset's 64 px is not a multiple of DINOv2's 14 px patch, so at ``quick`` pass
``encoder.resolution=56`` (every row then sees the same 56 px input); a value some row's encoder
refuses fails before the first row trains.

Each row is a normal run folder ``<out_dir>/<name>/`` (results.json, checkpoints/, planning.gif);
a finished row is read back, one whose checkpoint has the same training settings is re-planned,
not retrained (:mod:`dinowm_rl.evaluation.cells`). The oracle (CEM in the simulator)
does not depend on the encoder, so only the first row runs it. Writes ``encoder_ablation.md``,
``.csv``, ``.json`` and the bar chart ``encoder_ablation.png`` in ``out_dir`` (default
``runs/encoders-${env.name}-${preset.name}-seed${seed}``): success rate per encoder beside random
actions and doing nothing, and the paper's PushT figure where the row is one of its encoders.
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
from dinowm import CONF, check_overrides  # noqa: E402
from dinowm import run as run_recipe  # noqa: E402

from dinowm_rl.config import validate_config  # noqa: E402
from dinowm_rl.data.atomic import check_replaceable, mark_owned  # noqa: E402
from dinowm_rl.encoders import encoder_factory  # noqa: E402
from dinowm_rl.errors import DinoWMError  # noqa: E402
from dinowm_rl.evaluation.cells import run_cell  # noqa: E402
from dinowm_rl.evaluation.tables import VISUAL_ONLY, Column, columns_with_values, write_bar_chart, write_tables  # noqa: E402
from dinowm_rl.pipeline import check_encoder_values  # noqa: E402
from dinowm_rl.train import load_checkpoint  # noqa: E402

log = logging.getLogger("encoder_ablation")
KIND = "encoder_ablation"
DEFAULT_OUT = "runs/encoders-${env.name}-${preset.name}-seed${seed}"
#: the paper's Table 2 rows, in its order: registry name -> (row label, PushT success rate in the paper)
PAPER_ROWS = {"r3m": ("R3M", 0.42), "resnet18": ("ResNet", 0.20), "dino_cls": ("DINO CLS", 0.44),
              "dinov2_vits14": ("DINO Patch", 0.90)}


def compose_config(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("config", overrides=list(overrides))


def encoder_overrides(name: str) -> list[str]:
    """The overrides that make a main-recipe run use encoder ``name`` (see the module docstring)."""
    group = Path(CONF) / "encoder"
    family, colon, _ = name.partition(":")
    if (group / f"{name}.yaml").exists():
        return [f"encoder={name}"]
    if colon and (group / f"{family}.yaml").exists():
        return [f"encoder={family}", f"encoder.name={name}"]
    return [f"encoder.name={name}"]


def folder_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def run(overrides: list[str] = (), encoders: list[str] = tuple(PAPER_ROWS)) -> list[dict]:
    """Run the main recipe once per encoder; returns the table rows (also written to out_dir)."""
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    overrides = list(overrides)
    if not any(o.startswith("out_dir=") for o in overrides):
        overrides.append(f"out_dir={DEFAULT_OUT}")
    settings = validate_config(compose_config(overrides))
    for name in encoders:  # every row's encoder and its values are valid before the first row trains
        encoder_factory(name)
        check_encoder_values(validate_config(compose_config([*overrides, *encoder_overrides(name)])))
    out = Path(settings.out_dir)
    check_replaceable(out, KIND, "out_dir")
    out.mkdir(parents=True, exist_ok=True)
    mark_owned(out, KIND)
    table = []
    for i, name in enumerate(encoders):
        row_out = out / folder_name(name)
        row = [*overrides, *encoder_overrides(name), f"out_dir={row_out}"]
        if i > 0:
            row.append("eval.oracle=false")  # the simulator oracle is the same for every encoder
        log.info("row %d/%d: encoder %s -> %s", i + 1, len(encoders), name, row_out)
        results = run_cell(run_recipe, compose_config, row, row_out)
        trained_on = load_checkpoint(Path(results["checkpoint"]), mmap=True).get("encoder", {})
        label, paper = PAPER_ROWS.get(name, (None, None))
        ci, timings = results.get("success_rate_ci95") or [None, None], results.get("timings") or {}
        table.append({
            "encoder": name, "paper_row": label, "feature": trained_on.get("feature"),
            "tokens": trained_on.get("tokens", results["sizes"]["patches"]), "emb_dim": trained_on.get("emb_dim"),
            "weights": results["encoder_weights"], "pretrained": results["encoder_pretrained"],
            "success_rate": results["success_rate"],
            "ci95_low": ci[0], "ci95_high": ci[1],
            "random_success_rate": results["random_success_rate"],
            "do_nothing_success_rate": results["do_nothing_success_rate"],
            "visual_only_success_rate": results.get("visual_only_success_rate"),  # eval.visual_only=true
            "oracle_success_rate": results["oracle_success_rate"] if i == 0 else None,
            "paper_pusht_success_rate": paper, "n_episodes": results["n_episodes"],
            "final_val_loss": results["final_val_loss"], "out_dir": str(row_out),
            **{key: timings.get(key) for key in ("encode_s", "train_s", "evaluate_s")},
        })
    write_ablation(out, table, settings)
    return table


COLUMNS = [Column("encoder", "encoder"), Column("paper row", "paper_row"), Column("feature", "feature"),
           Column("tokens N", "tokens"), Column("width E", "emb_dim"), Column("weights", "weights"),
           Column("success", "success_rate", "{:.2f}"), Column("95 % low", "ci95_low", "{:.2f}"),
           Column("95 % high", "ci95_high", "{:.2f}"), Column("episodes", "n_episodes"),
           Column("random actions", "random_success_rate", "{:.2f}"),
           Column("do nothing", "do_nothing_success_rate", "{:.2f}"), Column("encode s", "encode_s", "{:.0f}"),
           Column("train s", "train_s", "{:.0f}"), Column("evaluate s", "evaluate_s", "{:.0f}")]
CSV_KEYS = ["encoder", "paper_row", "feature", "tokens", "emb_dim", "weights", "pretrained", "success_rate",
            "ci95_low", "ci95_high", "random_success_rate", "do_nothing_success_rate", "visual_only_success_rate",
            "oracle_success_rate", "paper_pusht_success_rate", "n_episodes", "final_val_loss", "encode_s", "train_s", "evaluate_s"]


def write_ablation(out: Path, table: list[dict], settings) -> None:
    """``encoder_ablation.md`` / ``.csv`` / ``.json`` and ``encoder_ablation.png`` in ``out``."""
    ev, env = settings.eval, settings.env.name
    oracle = table[0]["oracle_success_rate"] if table else None
    untrained = [r["encoder"] for r in table if not r["pretrained"]]
    head = (f"Encoders on {env}, preset {settings.preset.name}, {ev.n_episodes} episodes (eval.seed={ev.seed}), "
            f"budget {ev.budget} env steps, planner {settings.planner['name']}; Wilson 95 % intervals; "
            "times in seconds (a reused latent cache encodes nothing).\n"
            + (f"UNTRAINED (random) encoder weights: {', '.join(untrained)}; these rows are not the paper's "
               f"pre-trained encoders.\n" if untrained else "")
            + ("R3M and ResNet-18 share one architecture: untrained from the same seed they are the same network "
               "(identical latents), so their rows agree.\n" if {"r3m", "resnet18"} <= set(untrained) else "")
            + "Random actions and doing nothing do not use the encoder (same episodes in every row). "
            + (f"Oracle (CEM in the simulator, uses simulator state): {oracle:.2f}.\n\n" if oracle is not None else "\n\n"))
    columns = (COLUMNS + columns_with_values(table, VISUAL_ONLY)
               + ([Column("paper (PushT)", "paper_pusht_success_rate", "{:.2f}")] if env == "pusht" else []))
    meta = {"env": env, "preset": settings.preset.name, "preset_note": settings.preset.note,
            "n_episodes": ev.n_episodes, "eval_seed": ev.seed, "budget": ev.budget, "planner": dict(settings.planner)}
    paths = write_tables(out, KIND, head, columns, table, csv_keys=CSV_KEYS, meta=meta)
    first = table[0] if table else {}
    write_bar_chart(out / f"{KIND}.png", [r["paper_row"] or r["encoder"] for r in table],
                    [r["success_rate"] for r in table],
                    title=f"Encoders on {env} ({settings.preset.name} preset, {ev.n_episodes} episodes)",
                    lines={"random actions": first.get("random_success_rate"),
                           "do nothing": first.get("do_nothing_success_rate")})
    log.info("encoder ablation written to %s", paths["md"])


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     epilog="Other arguments are Hydra overrides of the main recipe's config.")
    parser.add_argument("--encoders", default=",".join(PAPER_ROWS),
                        help="comma-separated encoder names (default: the paper's four)")
    args, overrides = parser.parse_known_args(argv)
    check_overrides(overrides)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    try:
        run(overrides, [name.strip() for name in args.encoders.split(",") if name.strip()])
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv[1:])
