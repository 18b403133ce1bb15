"""DINO-WM on PushT, end to end: generate data, encode it once, train the predictor, plan with CEM.

    python recipes/dinowm_pusht.py                      # quick preset: a 2-core CPU in minutes
    python recipes/dinowm_pusht.py preset=paper         # the paper's sizes (GPU)
    python recipes/dinowm_pusht.py encoder.weights=/path/dinov2_vits14_pretrain.pth planner.optim_steps=10

Outputs in ``out_dir``: results.json, planning.gif (episodes beside their goals), losses.png,
checkpoints/ (last.pt, world_model.safetensors + .json).
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from dinowm_rl import DinoWMEnv, pipeline
from dinowm_rl.config import resolve_device, validate_config
from dinowm_rl.data import Normalizer
from dinowm_rl.data.atomic import write_json_atomic
from dinowm_rl.envs import ENVS, make_env
from dinowm_rl.errors import DinoWMError
from dinowm_rl.evaluation import plot_losses, run_protocol, sample_eval_episodes, write_episode_video
from dinowm_rl.evaluation.runner import score_start_states
from dinowm_rl.planners import make_planner
from dinowm_rl.planners.mpc import LatentMPC, RandomTokenPolicy
from dinowm_rl.runtime import malloc_tuned, reexec_with_tuned_malloc

log = logging.getLogger("dinowm_pusht")


def run(cfg: DictConfig) -> dict:
    t_start = time.time()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its per-storage INFO lines drown the progress bars
    validate_config(cfg)
    device = resolve_device(cfg.device)
    stages = set(cfg.stages)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}

    # 1. Offline data: scripted exploration in the real env, stored as a TorchRL memmap storage.
    t = time.time()
    dataset = pipeline.prepare_dataset(cfg, generate="generate" in stages)
    splits = pipeline.make_splits(cfg, dataset)
    timings["generate_s"] = time.time() - t

    # 2. Frozen encoder; every frame encoded once into an on-disk latent cache.
    t = time.time()
    encoder = pipeline.build_encoder(cfg, device)
    log.info("encoder %s, weights %s", encoder.info.name, encoder.info.weights_id)
    latents = pipeline.prepare_latents(cfg, dataset, encoder, build="encode" in stages)
    timings["encode_s"] = time.time() - t

    # 3. Predictor trained by teacher forcing on latent windows (or loaded from its checkpoint).
    t = time.time()
    if "train" in stages:
        model, trainer = pipeline.train_world_model(cfg, dataset, latents, splits, encoder, device)
        history, steps = trainer.history, trainer.steps
        action_norm, proprio_norm = splits.action_norm, splits.proprio_norm
    else:
        model, payload = pipeline.load_world_model(pipeline.checkpoint_path(cfg), device, encoder=encoder)
        history, steps = payload["history"], payload["steps"]
        action_norm, proprio_norm = (Normalizer.from_dict(payload["normalizers"][k]) for k in ("action", "proprio"))
    plot_losses(out / "losses.png", history, steps)
    timings["train_s"] = time.time() - t

    results = {}
    if "evaluate" in stages:
        # 4. The world model as a TorchRL env, and TorchRL's CEMPlanner planning in it.
        t = time.time()
        low, high = pipeline.normalized_action_bounds(cfg, action_norm)  # env's action box, normalised
        model_env = DinoWMEnv(model, low, high, alpha=cfg.env.alpha, precision=cfg.planner.precision, device=device)
        # planner=cem builds torchrl.modules.CEMPlanner(model_env, planning_horizon, optim_steps,
        # num_candidates, top_k), unmodified; other registry entries plug in the same way.
        planner_options = {k: v for k, v in OmegaConf.to_container(cfg.planner).items() if k != "name"}
        planner = make_planner(cfg.planner.name, model_env, **planner_options)
        log.info("planning with %s.%s in DinoWMEnv", type(planner).__module__, type(planner).__name__)
        mpc = LatentMPC(model_env, encoder, action_norm, proprio_norm, cfg.env.frameskip)

        # 5. Fixed protocol: goals 25 env steps ahead on validation trajectories, fixed budget.
        new_env = lambda: make_env(cfg.env.name, render_size=cfg.env.render_size, **cfg.env.options)  # noqa: E731
        episodes = sample_eval_episodes(dataset, splits.val_episodes, new_env(), cfg.eval.n_episodes,
                                        cfg.env.goal_offset, seed=cfg.seed)
        budget_tokens = cfg.eval.budget // cfg.env.frameskip
        planned = run_protocol(mpc, new_env, episodes, budget_tokens, planner, cfg.eval.parallel, cfg.seed,
                               record=cfg.eval.video_episodes, desc=f"plan ({cfg.planner.name})",
                               actions_per_plan=cfg.eval.actions_per_plan)
        random = {"success_rate": float("nan"), "episodes": []}
        if cfg.eval.random_baseline:
            low, high = model_env.action_spec.space.low.cpu(), model_env.action_spec.space.high.cpu()
            policy = RandomTokenPolicy(low, high, torch.Generator().manual_seed(cfg.seed))
            random = run_protocol(mpc, new_env, episodes, budget_tokens, policy, cfg.eval.parallel, cfg.seed,
                                  desc="random actions")
        if planned["frames"]:
            shown = planned["episodes"][: len(planned["frames"])]
            write_episode_video(out / "planning.gif", planned["frames"],
                                [episodes[s["episode"]].goal_pixels for s in shown],
                                [f"ep{s['episode']} {'SUCCESS' if s['success'] else 'fail'}" for s in shown])
        timings["evaluate_s"] = time.time() - t
        summary = lambda r: {k: v for k, v in r.items() if k not in ("episodes", "frames")}  # noqa: E731
        results = {
            "success_rate": planned["success_rate"],
            "random_success_rate": random["success_rate"],
            "n_episodes": len(episodes),
            "planner_summary": summary(planned),
            "random_summary": summary(random),
            "start_summary": score_start_states(episodes, ENVS.get(cfg.env.name).eval_state),
            "episodes": planned["episodes"],
            "random_episodes": random["episodes"],
            "plan_seconds": planned["seconds"],
        }

    info = encoder.info
    results.update({
        "env": cfg.env.name,
        "encoder": info.name,
        "encoder_weights": info.weights_id,
        "encoder_pretrained": info.pretrained,
        "planner": cfg.planner.name,
        "seed": cfg.seed,
        "preset": cfg.preset.name,
        "preset_note": cfg.preset.note,
        "sizes": {"resolution": info.resolution, "patches": info.num_patches, "history": cfg.model.history,
                  "predictor": OmegaConf.to_container(cfg.model), "planner": OmegaConf.to_container(cfg.planner),
                  "dataset_episodes": cfg.data.n_episodes, "dataset_steps": cfg.data.steps,
                  "dataset_episodes_moving_object": dataset.meta.get("episodes_moving_object"),
                  "eval_budget_env_steps": cfg.eval.budget, "goal_offset": cfg.env.goal_offset},
        "final_val_loss": history[-1]["val_loss"] if history else None,
        "timings": timings,
        "device": str(device),
        "malloc_tuned": malloc_tuned(),
        "wall_time_s": time.time() - t_start,
    })
    write_json_atomic(out / "results.json", results)
    log.info("success %.3f (random %.3f) over %s episodes; results in %s", results.get("success_rate", float("nan")),
             results.get("random_success_rate", float("nan")), results.get("n_episodes"), out / "results.json")
    return results


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except DinoWMError as err:  # user-fixable: one clear line, no traceback
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    reexec_with_tuned_malloc()  # CPU allocator setting, see dinowm_rl/runtime.py
    main()
