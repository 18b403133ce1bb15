"""The paper's ablations as config switches on the main recipe: Markdown, CSV and JSON tables.

    python recipes/ablations.py ablation=mask env=pusht          # Table 7: causal mask on/off x H in {1, 2, 3}
    python recipes/ablations.py ablation=data_scale env=pusht    # Table 5: dataset sizes, with image metrics
    python recipes/ablations.py ablation=decoder_loss env=pusht  # Table 6: decoder loss into the predictor or not
    python recipes/ablations.py ablation=mask env=wall --histories 1,2

Each row is a normal run of ``recipes/dinowm.py`` (``run()``) in ``<out_dir>/<row>/`` with the
row's overrides on top of the command line's, and everything else the same: the evaluation
episodes (``eval.seed``), budget and planner. ``mask`` and ``decoder_loss`` rows share one
dataset (``data.dir``); ``data_scale`` rows each generate their own, with ``decoder=transposed_conv``
so that the table has SSIM and PSNR of decoded open-loop predictions. ``decoder_loss`` rows train
the decoder in the predictor's steps (``decoder.joint=true``) with its loss on the predicted
latents kept out of the predictor (detached) or flowing into it
(``decoder.loss_into_predictor=true``), with SSIM and PSNR too. A finished row is read back, one
whose checkpoint has the same training settings is re-planned, not retrained
(:mod:`dinowm_rl.evaluation.cells`). The simulator oracle does not depend on the row, so only the first
row runs it. Every table gives each success rate with its episode count and Wilson 95 %
interval, so a difference can be told from episode noise.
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
from dinowm_rl.errors import ConfigError, DinoWMError  # noqa: E402
from dinowm_rl.evaluation.cells import run_cell  # noqa: E402
from dinowm_rl.evaluation.tables import VISUAL_ONLY, Column, columns_with_values, write_tables  # noqa: E402
from dinowm_rl.pipeline import check_encoder_values  # noqa: E402

log = logging.getLogger("ablations")
KIND = "ablation"
ABLATIONS = ("mask", "data_scale", "decoder_loss")
DEFAULT_OUT = "runs/ablation-{ablation}-${{env.name}}-${{preset.name}}-seed${{seed}}"


def mask_rows(histories: list[int]) -> list[tuple[str, dict, list[str]]]:
    """Table 7: the causal mask on and off, for each history length."""
    return [(f"{'mask' if causal else 'no-mask'}-H{h}", {"causal_mask": causal, "history": h},
             [f"model.causal_mask={str(causal).lower()}", f"model.history={h}"])
            for causal in (True, False) for h in histories]


def data_scale_rows(sizes: list[int], data_dir: str) -> list[tuple[str, dict, list[str]]]:
    """Table 5: one dataset size per row (its own dataset), with the decoder for image metrics."""
    return [(f"n{n}", {"trajectories": n}, [f"data.n_episodes={n}", f"data.dir={data_dir}-n{n}",
                                          "decoder=transposed_conv"]) for n in sizes]


def decoder_loss_rows() -> list[tuple[str, dict, list[str]]]:
    """Table 6: a decoder trained with the predictor, its loss kept out of the predictor or not."""
    return [(f"decoder-loss-{'into' if into else 'kept-out-of'}-predictor", {"loss_into_predictor": into},
             ["decoder=transposed_conv", "decoder.joint=true", f"decoder.loss_into_predictor={str(into).lower()}"])
            for into in (False, True)]


def run(ablation: str, overrides: list[str] = (), histories: list[int] = (1, 2, 3),
        sizes: list[int] | None = None) -> list[dict]:
    """Run every row of ``ablation``; returns the table rows (also written to out_dir)."""
    if ablation not in ABLATIONS:
        raise ConfigError(f"ablation={ablation!r} is not one of {', '.join(ABLATIONS)}.")
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    overrides = list(overrides)
    if not any(o.startswith("out_dir=") for o in overrides):
        overrides.append("out_dir=" + DEFAULT_OUT.format(ablation=ablation))
    settings = validate_config(compose_config(overrides))
    if ablation == "mask":
        rows = mask_rows(list(histories))
    elif ablation == "decoder_loss":
        rows = decoder_loss_rows()
    else:
        n = settings.data.n_episodes
        rows = data_scale_rows(sorted(set(sizes or [max(2, n // 4), max(2, n // 2), n])), settings.data.dir)
    for _, _, row_overrides in rows:  # every row's config is valid before the first one trains
        check_encoder_values(validate_config(compose_config([*overrides, *row_overrides])))
    out = Path(settings.out_dir)
    check_replaceable(out, KIND, "out_dir")
    out.mkdir(parents=True, exist_ok=True)
    mark_owned(out, KIND)
    table = []
    for i, (name, values, row_overrides) in enumerate(rows):
        row_out = out / name
        row = [*overrides, *row_overrides, f"out_dir={row_out}"]
        if i > 0:
            row.append("eval.oracle=false")  # the simulator oracle is the same for every row
        log.info("row %d/%d: %s -> %s", i + 1, len(rows), name, row_out)
        r = run_cell(run_recipe, compose_config, row, row_out)
        ci = r.get("success_rate_ci95") or [None, None]
        image = ((r.get("imagination") or {}).get("image_metrics") or {})
        table.append({"row": name, **values, "success_rate": r["success_rate"], "ci95_low": ci[0], "ci95_high": ci[1],
                      "n_episodes": r["n_episodes"], "random_success_rate": r["random_success_rate"],
                      "do_nothing_success_rate": r["do_nothing_success_rate"],
                      "visual_only_success_rate": r.get("visual_only_success_rate"),  # eval.visual_only=true
                      "oracle_success_rate": r["oracle_success_rate"] if i == 0 else None,
                      "ssim": image.get("ssim"), "psnr": image.get("psnr"), "lpips": image.get("lpips"),
                      "final_val_loss": r["final_val_loss"], "out_dir": str(row_out)})
    write_ablation(out, ablation, table, settings)
    return table


def write_ablation(out: Path, ablation: str, table: list[dict], settings) -> None:
    ev = settings.eval
    keys = {"mask": [Column("causal mask", "causal_mask"), Column("H", "history")],
            "data_scale": [Column("trajectories", "trajectories"), Column("SSIM", "ssim", "{:.3f}"),
                           Column("PSNR (dB)", "psnr", "{:.1f}"), Column("LPIPS", "lpips", "{:.3f}")],
            "decoder_loss": [Column("decoder loss into predictor", "loss_into_predictor"),
                             Column("SSIM", "ssim", "{:.3f}"), Column("PSNR (dB)", "psnr", "{:.1f}")]}[ablation]
    columns = [Column("row", "row"), *keys, Column("success", "success_rate", "{:.2f}"),
               Column("95 % low", "ci95_low", "{:.2f}"), Column("95 % high", "ci95_high", "{:.2f}"),
               Column("episodes", "n_episodes"), *columns_with_values(table, VISUAL_ONLY),
               Column("random", "random_success_rate", "{:.2f}"),
               Column("do nothing", "do_nothing_success_rate", "{:.2f}"), Column("val loss", "final_val_loss", "{:.4f}")]
    oracle = table[0]["oracle_success_rate"] if table else None
    head = (f"Ablation {ablation} on {settings.env.name}, preset {settings.preset.name}, {ev.n_episodes} episodes "
            f"(eval.seed={ev.seed}), budget {ev.budget} env steps, planner {settings.planner['name']}"
            + ("; " if ablation == "mask" else f", history H = {settings.model.history}; ")
            + "Wilson 95 % intervals.\n"
            + ("With H = 1 the window holds one frame, so the mask hides nothing: both H = 1 rows train the "
               "same model. Without the mask, teacher-forced training sees the frames it predicts, so its val "
               "loss is not comparable with the masked rows'.\n" if ablation == "mask" else "")
            + ("LPIPS: not computed (its backbone weights are unavailable offline).\n" if ablation == "data_scale" else "")
            + ("val loss: world model plus decoder (what each row optimised).\n" if ablation == "decoder_loss" else "")
            + (f"Oracle (CEM in the simulator, uses simulator state): {oracle:.2f}.\n\n" if oracle is not None else "\n"))
    meta = {"ablation": ablation, "env": settings.env.name, "preset": settings.preset.name,
            "n_episodes": ev.n_episodes, "eval_seed": ev.seed, "budget": ev.budget, "planner": dict(settings.planner)}
    paths = write_tables(out, f"ablation_{ablation}", head, columns, table, meta=meta)
    log.info("ablation %s written to %s", ablation, paths["md"])


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     epilog="Other arguments are Hydra overrides of the main recipe's config.")
    parser.add_argument("--histories", default="1,2,3", help="history lengths of ablation=mask")
    parser.add_argument("--sizes", default="", help="trajectory counts of ablation=data_scale "
                                                    "(default: a quarter, a half and all of data.n_episodes)")
    args, rest = parser.parse_known_args(argv)
    ablation = [a.split("=", 1)[1] for a in rest if a.startswith("ablation=")]
    overrides = [a for a in rest if not a.startswith("ablation=")]
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    if len(ablation) != 1:
        log.error("give one ablation=NAME, one of %s", ", ".join(ABLATIONS))
        sys.exit(2)
    check_overrides(overrides)
    try:
        run(ablation[0], overrides, [int(h) for h in args.histories.split(",") if h.strip()],
            [int(n) for n in args.sizes.split(",") if n.strip()] or None)
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv[1:])
