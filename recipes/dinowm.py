"""DINO-WM on any registered env: generate data, encode it once, train the predictor, plan.

    python recipes/dinowm.py env=pusht                # quick preset: a 2-core CPU in minutes
    python recipes/dinowm.py env=point planner=cem_plan
    python recipes/dinowm.py preset=paper             # the paper's sizes (GPU)
    python recipes/dinowm.py stages=[evaluate]        # re-plan with the trained checkpoint
    torchrun --nproc_per_node=4 recipes/dinowm.py preset=paper   # DDP training on 4 GPUs (gloo on CPU)

Each stage does its own work and reads what earlier runs left on disk, checked:
``generate`` -> data.dir, ``encode`` -> data.dir/latents, ``train`` -> out_dir/checkpoints,
``evaluate`` -> out_dir/results.json + planning.gif. Outputs a stage replaces are first marked
``*.stale.*``, so a run that fails half-way never leaves old results looking current.
"""
from __future__ import annotations

import sys
from pathlib import Path

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()

from dinowm_rl import command_line  # noqa: E402  (light: Hydra and the config schema, no torch)

CONF = str(Path(__file__).resolve().parent / "conf")  # absolute: dinowm_pusht.py imports this module


def check_overrides(argv: list[str]) -> None:
    """Compose and validate the command line's config before Hydra's own entry point and before
    torch is imported: an unknown group option (``planner=nope``), key or value is one line on
    stderr with exit code 2 within seconds, not Hydra's text and exit 1 after the imports."""
    command_line.check_overrides(CONF, argv)


def quick_encoder_hint(hydra_error: str) -> str | None:
    """See :func:`dinowm_rl.command_line.quick_encoder_hint` (this recipe's config tree)."""
    return command_line.quick_encoder_hint(CONF, hydra_error)


if __name__ == "__main__":
    check_overrides(sys.argv[1:])

import dataclasses  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from functools import partial  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from dinowm_rl import pipeline  # noqa: E402
from dinowm_rl.config import RunConfig, resolve_device, validate_config  # noqa: E402
from dinowm_rl.data.atomic import write_json_atomic  # noqa: E402
from dinowm_rl.errors import DinoWMError  # noqa: E402
from dinowm_rl.evaluation import plot_losses, write_episode_video  # noqa: E402
from dinowm_rl.evaluation.setup import planning_model_env, prepare_evaluation  # noqa: E402
from dinowm_rl.evaluation.runner import run_oracle_protocol, score_start_states  # noqa: E402
from dinowm_rl.runtime import malloc_tuned, resolve_precision  # noqa: E402
from dinowm_rl.train.distributed import World, init_distributed, shutdown_distributed  # noqa: E402

log = logging.getLogger("dinowm")


def run(cfg: DictConfig) -> dict:
    """Run the configured stages; returns the results (empty without the evaluate stage)."""
    t_start = time.time()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its per-storage INFO lines drown the progress bars
    settings = validate_config(cfg)  # types, ranges, unknown keys
    # torchrun: join the process group; rank 0 generates and writes, all ranks encode, train and plan a share
    world, device = init_distributed(resolve_device(settings.device))
    if not world.is_main:
        logging.getLogger().setLevel(logging.WARNING)  # one readable log: rank 0's
    pipeline.preflight(settings)  # names, options, folders, checkpoints: all before any work
    stages, out = set(settings.stages), Path(settings.out_dir)
    timings: dict[str, float] = {}

    # The frozen encoder, built first so that bad weights fail before any generation; none at all
    # for a model that learns its own encoder from pixels (its weights are then never read).
    reads_frames = bool(stages - {"generate"})
    encoder = pipeline.model_encoder(settings, device) if reads_frames else None
    if encoder is not None:
        log.info("encoder %s, weights %s", encoder.info.name, encoder.info.weights_id)
    elif reads_frames:
        log.info("model=%s learns its own encoder from pixels: the frozen encoder (encoder=%s) is not used, "
                 "so it is not built and its weights are not read", settings.model.name, settings.encoder.name)

    # 1. Offline data: scripted exploration in the real env, stored as a TorchRL memmap storage.
    #    Opened (and checked) once; later stages reuse it.
    dataset = None
    if "generate" in stages and world.is_main:
        t = time.time()
        dataset = pipeline.generate(settings)
        timings["generate_s"] = time.time() - t
    world.barrier()  # the other ranks open what rank 0 wrote
    needs_data = bool(stages & {"encode", "train"}) or ("evaluate" in stages and settings.env.goal_source == "replay")
    if dataset is None and needs_data:
        dataset = pipeline.open_dataset(settings)

    # 2. Every frame encoded once into an on-disk latent cache, tied to its dataset.
    latents = None
    if "encode" in stages:  # under torchrun each rank encodes its share of the frames
        t = time.time()
        latents = pipeline.encode(settings, dataset, encoder, world)
        timings["encode_s"] = time.time() - t

    # 3. Predictor trained by teacher forcing on latent windows.
    if "train" in stages:
        t = time.time()
        if latents is None:
            latents = pipeline.open_latents(settings, dataset, encoder)  # None for pixel-space models
        if world.is_main:
            pipeline.mark_stale(out, pipeline.EVAL_OUTPUTS + pipeline.TRAIN_OUTPUTS)  # inputs checked: now replace
        world.barrier()
        splits = pipeline.split(settings, dataset.n_episodes)
        trainer = pipeline.train_world_model(settings, dataset, latents, splits, encoder, device, world)
        for member in range(1, settings.train.ensemble):  # train.ensemble: the other members, own seeds
            log.info("ensemble member %d of %d", member + 1, settings.train.ensemble)
            pipeline.train_world_model(settings, dataset, latents, splits, encoder, device, world, member=member)
        if world.is_main:  # rank 0 alone plots and trains the decoder
            plot_losses(out / "losses.png", trainer.epoch_log, trainer.step_losses)
            if settings.decoder.name != "none" and not settings.decoder.joint:  # own loop, detached latents
                pipeline.train_frame_decoder(settings, dataset, latents, splits, device)
        world.barrier()  # the checkpoints (and decoder) are complete before anyone plans with them
        timings["train_s"] = time.time() - t

    if "evaluate" not in stages:
        log.info("stages %s done; no evaluate stage, so %s is left as it was", settings.stages, out / "results.json")
        shutdown_distributed()
        return {}

    # 4. Plan with the saved world model, as a TorchRL env, on the fixed protocol (under torchrun
    #    every rank plans its share of the episode batches; rank 0 gathers them and writes).
    t = time.time()
    if world.is_main:
        pipeline.mark_stale(out, pipeline.EVAL_OUTPUTS)
    results = evaluate(settings, encoder, device, out, dataset, world)
    shutdown_distributed()
    if not world.is_main:
        return {}
    timings["evaluate_s"] = time.time() - t
    results.update({"timings": timings, "device": str(device), "malloc_tuned": malloc_tuned(),
                    "wall_time_s": time.time() - t_start})
    write_json_atomic(out / "results.json", results)
    if results["metric"] == "chamfer":
        log.info("chamfer distance %.3f (random %s, do nothing %.3f, oracle in the simulator %s) over %d episodes",
                 results["chamfer_distance"], reference_figure(results["random_chamfer_distance"], "eval.random_baseline"),
                 results["do_nothing_chamfer_distance"], reference_figure(results["oracle_chamfer_distance"], "eval.oracle"),
                 results["n_episodes"])
    oracle_note = ("" if results["oracle_n_episodes"] in (0, results["n_episodes"])
                   else f" on the first {results['oracle_n_episodes']} episodes")
    log.info("success %.3f (random %s, do nothing %.3f, oracle in the simulator %s%s) over %d episodes; results in %s",
             results["success_rate"], reference_figure(results["random_success_rate"], "eval.random_baseline"),
             results["start_summary"]["success_rate"], reference_figure(results["oracle_success_rate"], "eval.oracle"),
             oracle_note, results["n_episodes"], out / "results.json")
    return results


def reference_figure(value: float, switch: str) -> str:
    """A reference row's figure for the final log line, or which switch left it out (NaN in results.json)."""
    return f"{value:.3f}" if value == value else f"not run [{switch}=false]"


def evaluate(settings: RunConfig, encoder, device, out: Path, dataset=None, world: World | None = None) -> dict:
    """Planner, random baseline and oracle on the same episodes; writes planning.gif, returns results.

    ``dataset`` (replay goals) is opened here unless the caller already holds it. Under torchrun
    the planner and oracle episodes are shared among the ranks (the same rows as one process);
    the random baseline (one generator over all episodes), video and results are rank 0's, and
    only rank 0 gets the results (the others get an empty dict)."""
    world = world if world is not None else World()
    setup = prepare_evaluation(settings, encoder, device, dataset, world)
    ev, probe, episodes, payload, dataset = settings.eval, setup.probe, setup.episodes, setup.payload, setup.dataset
    with_decoder = settings.decoder.name != "none"
    planned = setup.run_planner(record=ev.video_episodes, imagine=with_decoder)
    visual_only = {"success_rate": None, "episodes": []}
    if ev.visual_only and settings.env.alpha > 0 and not setup.uses_simulator_state:
        # the same checkpoint, episodes and planner, with env.alpha=0: the latents' share of the success
        no_proprio = dataclasses.replace(settings, env=dataclasses.replace(settings.env, alpha=0.0))
        visual_env = planning_model_env(no_proprio, setup.members, encoder, probe, device)  # the loaded models
        visual_only = setup.run(setup.planner_in(visual_env), "plan, visual cost only (env.alpha=0)", visual_env)
    oracle = {"success_rate": float("nan"), "episodes": []}
    # eval.oracle_episodes > 0: the simulator oracle (the costliest row on CPU) on the first N episodes only
    oracle_on = episodes[: ev.oracle_episodes] if ev.oracle_episodes else episodes
    if ev.oracle:  # the same episodes, budget and search sizes, planned in the real simulator
        oracle = run_oracle_protocol(partial(pipeline.make_eval_env, settings), probe, oracle_on,
                                     min(setup.budget_tokens, setup.horizon) if ev.mode == "open_loop"
                                     else setup.budget_tokens, settings.env.frameskip,
                                     pipeline.oracle_config(settings), progress=settings.progress and world.is_main,
                                     world=world)
    if not world.is_main:
        return {}
    setup.world = World()  # what follows runs on rank 0 alone
    random = {"success_rate": float("nan"), "episodes": []}
    if ev.random_baseline:
        random = setup.run(setup.random_policy(), "random actions")
    if planned["frames"]:
        shown = planned["episodes"][: len(planned["frames"])]
        write_episode_video(out / "planning.gif", planned["frames"], [episodes[s["episode"]].goal_pixels for s in shown],
                            [f"ep{s['episode']} {'SUCCESS' if s['success'] else 'fail'}" for s in shown])

    imagination = imagine(settings, setup, encoder, device, out, planned) if with_decoder else None
    summary = lambda r: {k: v for k, v in r.items() if k not in ("episodes", "frames", "imagined")}  # noqa: E731
    start = score_start_states(episodes, probe)  # the "do nothing" row
    data_spec = dataset.spec.to_dict() if dataset is not None else payload.get("dataset", {})
    info = encoder.info if encoder is not None else None  # None: the model learns its own encoder from pixels
    trained_epochs = len(payload.get("epoch_log") or [])  # model presets may give a baseline fewer
    headline = {}
    if probe.metric == "chamfer":  # particle and rope envs: the paper reports the mean chamfer distance
        for name, r in (("", planned), ("random_", random), ("do_nothing_", start), ("oracle_", oracle)):
            headline[f"{name}chamfer_distance"] = r.get("mean_chamfer_dist", float("nan"))
    return {
        "metric": probe.metric,
        **headline,
        "success_rate": planned["success_rate"],
        "random_success_rate": random["success_rate"],
        "do_nothing_success_rate": start["success_rate"],
        "oracle_success_rate": oracle["success_rate"],  # CEM in the real simulator: uses simulator state
        # eval.visual_only: the same planner with the cost's proprio term off (null when not run)
        "visual_only_success_rate": visual_only["success_rate"],
        "visual_only_success_rate_ci95": visual_only.get("success_rate_ci95"),
        "visual_only_episodes": visual_only["episodes"],
        # Wilson 95 % intervals of the success rates over these episodes
        "success_rate_ci95": planned.get("success_rate_ci95"),
        "random_success_rate_ci95": random.get("success_rate_ci95"),
        "oracle_success_rate_ci95": oracle.get("success_rate_ci95"),
        # the oracle's episodes (the first oracle_n_episodes) and the planner's success on exactly those
        "oracle_n_episodes": len(oracle["episodes"]),
        "success_rate_on_oracle_episodes": _success_on(planned["episodes"][: len(oracle["episodes"])]),
        "n_episodes": len(episodes),
        "eval_seed": ev.seed,
        "goal_source": settings.env.goal_source,
        "planner_summary": summary(planned),
        "random_summary": summary(random),
        "oracle_summary": summary(oracle),
        "oracle_episodes": oracle["episodes"],
        "mode": ev.mode,
        "start_summary": start,
        "episodes": planned["episodes"],
        "random_episodes": random["episodes"],
        "plan_seconds": planned["seconds"],
        "checkpoint": str(setup.checkpoint),
        "env": settings.env.name,
        **encoder_fields(info, payload, trained_epochs),
        "planner": settings.planner["name"],
        # train.ensemble > 1: candidates scored in every member (eval.pessimism: weight of their disagreement)
        "ensemble": settings.train.ensemble,
        "ensemble_pessimism": ev.pessimism if settings.train.ensemble > 1 else None,
        # planner=oracle: success_rate itself is the simulator's (an upper bound, not the method)
        "planner_uses_simulator_state": setup.uses_simulator_state,
        "seed": settings.seed,
        "preset": settings.preset.name,
        "preset_note": settings.preset.note,
        # the frozen encoder's input size and patches; a pixel-space model: the frames it reads, no patches
        "sizes": {"resolution": info.resolution if info else settings.env.render_size,
                  "patches": info.num_patches if info else None,
                  "predictor": payload["world_model_config"], "planner": dict(settings.planner),
                  "precision": resolve_precision(ev.precision, device),
                  # the data actually used (read from the dataset or checkpoint, not the config)
                  "dataset_episodes": data_spec.get("n_episodes"), "dataset_steps": data_spec.get("steps"),
                  "dataset_episodes_moving_object": dataset.meta.get("episodes_moving_object") if dataset else None,
                  "eval_budget_env_steps": ev.budget, "goal_offset": settings.env.goal_offset,
                  # epochs the checkpoint was trained for (model presets may give a baseline fewer)
                  "trained_epochs": trained_epochs},
        "final_val_loss": payload["epoch_log"][-1]["val_loss"] if payload.get("epoch_log") else None,
        "imagination": imagination,  # decoder=transposed_conv: open-loop errors and image metrics
    }


def encoder_fields(info, payload: dict, trained_epochs: int) -> dict:
    """results.json's encoder keys: the frozen encoder the world model planned on, or, for a model
    that learns its own encoder from pixels (the baselines), null, with ``model_note`` saying so,
    because ``encoder.*`` (and the preset note's encoder) played no part in that run, and that the
    preset note's predictor sizes and epochs are DINO-WM's, not this model's. ``encoder_note``
    says in words what the planned-on encoder's weights were: ``preset_note`` describes the preset's own
    encoder, which a command-line ``encoder=`` may have replaced."""
    entry = pipeline.checkpoint_entry(payload)
    if entry.inputs != "pixels":
        return {"encoder": info.name, "encoder_weights": info.weights_id, "encoder_pretrained": info.pretrained,
                "encoder_note": info.weights_note()}
    return {"encoder": None, "encoder_weights": None, "encoder_pretrained": False,
            "model_note": f"model={entry.name} learns its own encoder from pixels, trained from scratch for "
                          f"{trained_epochs} epochs: preset_note describes the preset's DINO-WM run, whose encoder "
                          f"was not used here and whose predictor sizes and epochs do not apply (this model's are "
                          f"sizes.predictor and sizes.trained_epochs)"}


def _success_on(episodes: list[dict]) -> float:
    """Success rate over these episode summaries (NaN for none)."""
    return sum(bool(e["success"]) for e in episodes) / len(episodes) if episodes else float("nan")


def imagine(settings: RunConfig, setup, encoder, device, out: Path, planned: dict) -> dict:
    """Open-loop imagination of validation trajectories, decoded (imagination.png, latent_error.png),
    and the shown episodes' executed frames above what the model expected (planning_imagined.gif)."""
    from dinowm_rl.data import Normalizer
    from dinowm_rl.evaluation.imagination import openloop_imagination, plot_latent_error, write_imagination_grid

    decoder, report = pipeline.load_frame_decoder(setup.checkpoint.parent / pipeline.DECODER_FILE, device)
    dataset = setup.dataset if setup.dataset is not None else pipeline.open_dataset(settings)
    latents = pipeline.open_latents(settings, dataset, encoder)
    val = pipeline.split(settings, dataset.n_episodes).val_episodes[: settings.decoder.trajectories]
    norms = setup.payload["normalizers"]
    model_env = getattr(setup.model_env, "members", [setup.model_env])[0]  # an ensemble: member 0 imagines
    result = openloop_imagination(model_env, latents, dataset, val, Normalizer.from_dict(norms["action"]),
                                  Normalizer.from_dict(norms["proprio"]), settings.env.frameskip,
                                  settings.decoder.steps, decoder=decoder)
    write_imagination_grid(out / "imagination.png", result.pop("truth"), result.pop("decoded"))
    plot_latent_error(out / "latent_error.png", result)
    write_image_metrics_table(out, settings, result)
    if planned.get("imagined"):
        write_planning_imagination(out / "planning_imagined.gif", decoder, planned, setup, settings.env.frameskip)
    log.info("imagination: SSIM %.3f, PSNR %.1f dB over %d steps (decoder ceiling SSIM %.3f); %s",
             result["image_metrics"]["ssim"], result["image_metrics"]["psnr"], len(result["steps_ahead"]),
             result["image_metrics"]["decoder_ceiling"]["ssim"], out / "imagination.png")
    return {**result, "decoder_training": report}


def write_image_metrics_table(out: Path, settings: RunConfig, result: dict) -> None:
    """``image_metrics.md/.csv/.json``: the paper's Table 9 layout (decoded open-loop predictions
    against the true frames), with the decoder's own ceiling as a second row."""
    from dinowm_rl.evaluation.tables import Column, write_tables

    m = result["image_metrics"]
    rows = [{"row": f"{settings.encoder.name} predictor, open loop", **{k: m[k] for k in ("ssim", "psnr", "lpips")}},
            {"row": "decoded true latents (decoder ceiling)", **m["decoder_ceiling"], "lpips": None}]
    head = (f"Decoded predictions on {settings.env.name}: {result['n_trajectories']} validation trajectories x "
            f"{len(result['steps_ahead'])} tokens, preset {settings.preset.name}. LPIPS: {m['lpips_status']}.\n\n")
    write_tables(out, "image_metrics", head, [Column("", "row"), Column("SSIM", "ssim", "{:.3f}"),
                                              Column("PSNR (dB)", "psnr", "{:.1f}"), Column("LPIPS", "lpips", "{:.3f}")],
                 rows, meta={"env": settings.env.name, "preset": settings.preset.name})


def write_planning_imagination(path: Path, decoder, planned: dict, setup, frameskip: int) -> None:
    """Per shown episode and executed token: the real frame after it above the decoded frame the
    model predicted for it; the right panel holds the goal above the start frame."""
    import numpy as np
    import torch
    from PIL import Image

    episodes, goals, labels = [], [], []
    for frames, latents, score in zip(planned["frames"], planned["imagined"], planned["episodes"]):
        with torch.no_grad():
            decoded = (decoder(latents.to(next(decoder.parameters()).device)).cpu().numpy() * 255).astype(np.uint8)
        size = frames[0].shape[0]
        if decoded.shape[1] != size:  # the decoder draws at the dataset's frame size
            decoded = np.stack([np.asarray(Image.fromarray(d).resize((size, size))) for d in decoded])
        real = [frames[min((t + 1) * frameskip, len(frames) - 1)] for t in range(len(decoded))]
        episodes.append([np.concatenate([r, d], axis=0) for r, d in zip(real, decoded)])
        goal = setup.episodes[score["episode"]].goal_pixels
        goals.append(np.concatenate([goal, frames[0]], axis=0))
        labels.append(f"ep{score['episode']} real / imagined")
    write_episode_video(path, episodes, goals, labels, fps=4)


@hydra.main(config_path=CONF, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except DinoWMError as err:  # user-fixable: one clear line, no traceback
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main()
