"""Where does the gap between the learned model and a perfect one come from? Same episodes, four rows.

    python recipes/dinowm.py env=pusht          # train first (or point eval.checkpoint at a run)
    python recipes/diagnose.py env=pusht        # same config: same checkpoint, episodes and planner
    python recipes/diagnose.py env=pusht eval.seed=0 eval.n_episodes=50   # on the tuning episodes

On the episodes of ``eval.seed`` it plans with the configured planner

* in the learned model (the method's figure),
* in the real simulator (:class:`~dinowm_rl.simulator_env.SimulatorModelEnv`: the *same* planner
  class, options, action tokens, cost and sampling seeds; ORACLE, it reads simulator state),
* in the real simulator again, but minimising the *model's own* latent cost of the true frames
  (:class:`~dinowm_rl.evaluation.diagnosis.TrueFrameCost`): a perfect predictor with this
  encoder, ``env.alpha`` and planner (``perfect_predictor``; for the baselines, their own encoder
  and latent distance),

beside random actions and doing nothing, and measures how well the model's planning cost ranks
the planner's first-iteration candidates compared with the simulator's (Spearman rank
correlation, top-k overlap, regret) at each episode's start, for every horizon 1..H, and the same
figures for the true final frames of those candidates, encoded and scored by the model's own cost
(the ceiling a perfect predictor reaches with this encoder and cost).

Writes ``${out_dir}/diagnosis/diagnosis.json`` and ``diagnosis.md`` (a table). Needs a trained
checkpoint: ``${out_dir}/checkpoints/last.pt`` or ``eval.checkpoint``. See docs/evaluation.md.
"""
from __future__ import annotations

import sys
from pathlib import Path

from dinowm_rl.runtime import reexec_with_tuned_malloc

if __name__ == "__main__":  # first: a restart (CPU allocator setting, dinowm_rl/runtime.py) then repeats no import
    reexec_with_tuned_malloc()
    from dinowm_rl.command_line import check_overrides as check_command_line  # light: no torch yet

    check_command_line(Path(__file__).resolve().parent / "conf", sys.argv[1:])  # a typo is one line and exit 2 before the imports

import logging  # noqa: E402
import time  # noqa: E402

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dinowm import CONF  # noqa: E402  (the main recipe's config tree)

from dinowm_rl import pipeline  # noqa: E402
from dinowm_rl.config import resolve_device, validate_config  # noqa: E402
from dinowm_rl.data.atomic import write_json_atomic, write_text_atomic  # noqa: E402
from dinowm_rl.errors import CheckpointError, ConfigError, DinoWMError  # noqa: E402
from dinowm_rl.evaluation.diagnosis import (TrueFrameCost, agreement_at_starts,  # noqa: E402
                                            prediction_error_by_step, true_frame_agreement)
from dinowm_rl.evaluation.runner import score_start_states  # noqa: E402
from dinowm_rl.evaluation.setup import prepare_evaluation, simulator_env  # noqa: E402

log = logging.getLogger("diagnose")
ROWS = ("model", "perfect_predictor", "oracle_same_planner", "random", "do_nothing")


def run(cfg: DictConfig) -> dict:
    """Run the diagnosis; returns what ``diagnosis.json`` holds."""
    t_start = time.time()
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    settings = validate_config(cfg)
    device = resolve_device(settings.device)
    if settings.train.ensemble > 1:  # its rows read one model's latents and cost
        raise ConfigError(f"config key 'train.ensemble'={settings.train.ensemble}: diagnose.py diagnoses one world "
                          f"model; pass train.ensemble=1 to diagnose member 0")
    pipeline.check_choices(settings)  # a wrong name or option is named before a missing checkpoint
    ckpt = pipeline.checkpoint_path(settings)
    if not ckpt.is_file():
        raise CheckpointError(f"{ckpt}: no trained world model to diagnose; train it first with "
                              f"`python recipes/dinowm.py` and the same overrides, or set eval.checkpoint=PATH")
    encoder = pipeline.model_encoder(settings, device)  # None: the model learns its own from pixels
    setup = prepare_evaluation(settings, encoder, device)
    name, timings, rows = settings.planner["name"], {}, {}

    t = time.time()
    if setup.uses_simulator_state:
        raise ConfigError(f"planner={name} already plans in the simulator; diagnose a planner that plans in the model")
    rows["model"] = setup.run(setup.planner, f"plan ({name}) in the model")
    timings["model_s"] = time.time() - t
    t = time.time()
    simulator = setup.simulator_env()
    rows["oracle_same_planner"] = setup.run(setup.planner_in(simulator), f"plan ({name}) in the simulator", simulator)
    rows["oracle_same_planner"]["uses_simulator_state"] = True
    timings["oracle_same_planner_s"] = time.time() - t
    if settings.eval.perfect_predictor:
        # plan on true frames, scored by the model's own cost (any model env: the baselines encode
        # the true frames through their initial_state)
        t = time.time()
        cost = TrueFrameCost(setup.model_env, lambda: pipeline.make_eval_env(settings))
        perfect = simulator_env(settings, setup.payload, cost_fn=cost)
        try:
            rows["perfect_predictor"] = setup.run(setup.planner_in(perfect), f"plan ({name}) on true frames", perfect)
        finally:
            perfect.close(), cost.close()
        rows["perfect_predictor"]["uses_simulator_state"] = True
        timings["perfect_predictor_s"] = time.time() - t
    t = time.time()
    rows["random"] = setup.run(setup.random_policy(), "random actions")
    timings["random_s"] = time.time() - t
    rows["do_nothing"] = score_start_states(setup.episodes, setup.probe)

    t = time.time()
    options = pipeline.planner_options(settings)
    agreement = agreement_at_starts(setup.model_env, simulator, setup.make_envs, setup.episodes,
                                    n_candidates=int(options.get("num_candidates", 64)), horizon=setup.horizon,
                                    top_k=int(options.get("top_k", 10)), parallel=settings.eval.parallel,
                                    seed=settings.eval.seed)
    timings["agreement_s"] = time.time() - t
    t = time.time()
    ceiling = None
    if hasattr(setup.model_env, "encode_observations"):  # frame latents: the encoder's own ceiling
        ceiling = true_frame_agreement(setup.model_env, lambda: pipeline.make_eval_env(settings),
                                       simulator.to_env_actions, setup.episodes,
                                       n_candidates=int(options.get("num_candidates", 64)), horizon=setup.horizon,
                                       top_k=int(options.get("top_k", 10)), parallel=settings.eval.parallel,
                                       seed=settings.eval.seed)
    agreement["true_frames"] = ceiling
    timings["true_frame_agreement_s"] = time.time() - t
    t = time.time()
    steps = min(setup.budget_tokens, 2 * setup.horizon)  # past the planning horizon too: does the error grow?
    prediction = prediction_error_by_step(setup.model_env, setup.make_envs, setup.episodes, steps,
                                          settings.eval.parallel, settings.eval.seed)
    # the same with one raw action held over each token (smooth, as the explorer's data move)
    held = prediction_error_by_step(setup.model_env, setup.make_envs, setup.episodes, steps, settings.eval.parallel,
                                    settings.eval.seed, repeat=settings.env.frameskip)
    timings["prediction_error_s"] = time.time() - t
    simulator.close()

    model_sr, oracle_sr = rows["model"]["success_rate"], rows["oracle_same_planner"]["success_rate"]
    result = {
        "env": settings.env.name, "preset": settings.preset.name, "planner": name,
        "planner_options": dict(options), "planning_cost": settings.eval.planning_cost,
        "horizon_to_budget": settings.eval.horizon_to_budget, "eval_seed": settings.eval.seed,
        "n_episodes": len(setup.episodes), "budget_env_steps": settings.eval.budget,
        "checkpoint": str(setup.checkpoint), "encoder_weights": encoder.info.weights_id if encoder is not None else None,
        "encoder_pretrained": encoder.info.pretrained if encoder is not None else False,
        "rows": {k: _summary(v) for k, v in rows.items()},
        "model_to_oracle_ratio": model_sr / oracle_sr if oracle_sr > 0 else float("nan"),
        # what a perfect predictor with this encoder and cost reaches, against the oracle
        "perfect_predictor_to_oracle_ratio": (rows["perfect_predictor"]["success_rate"] / oracle_sr
                                              if "perfect_predictor" in rows and oracle_sr > 0 else float("nan")),
        "cost_agreement": agreement,
        "prediction_error": prediction,
        "prediction_error_held_actions": held,
        "episodes": {k: rows[k]["episodes"] for k in ("model", "perfect_predictor", "oracle_same_planner", "random")
                     if k in rows},
        "timings": timings, "wall_time_s": time.time() - t_start,
    }
    out = Path(settings.out_dir) / "diagnosis"
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "diagnosis.json", result)
    write_text_atomic(out / "diagnosis.md", markdown(result))
    log.info("success: model %.3f, same planner in the simulator %.3f (ratio %.2f), random %.3f, do nothing %.3f "
             "over %d episodes; rank correlation at H=%d: %.3f; %s", model_sr, oracle_sr,
             result["model_to_oracle_ratio"], rows["random"]["success_rate"], rows["do_nothing"]["success_rate"],
             len(setup.episodes), setup.horizon, agreement["by_horizon"][setup.horizon]["rank_correlation"],
             out / "diagnosis.md")
    return result


def _summary(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in ("episodes", "frames", "imagined")}


def markdown(result: dict) -> str:
    """The diagnosis as a short markdown report."""
    lines = [f"# Diagnosis: {result['env']} ({result['preset']}), planner {result['planner']}, "
             f"cost {result['planning_cost']}, eval.seed {result['eval_seed']}, {result['n_episodes']} episodes", "",
             "| planning in | success | 95 % interval | mean distances |", "| --- | --- | --- | --- |"]
    for key in ROWS:
        if key not in result["rows"]:
            continue
        r = result["rows"][key]
        ci = r.get("success_rate_ci95") or [float("nan")] * 2
        dists = ", ".join(f"{k[5:]} {v:.3g}" for k, v in r.items() if k.startswith("mean_"))
        lines.append(f"| {key} | {r['success_rate']:.3f} | [{ci[0]:.2f}, {ci[1]:.2f}] | {dists} |")
    lines += ["", f"model / oracle success ratio: {result['model_to_oracle_ratio']:.2f}; perfect predictor / oracle: "
              f"{result.get('perfect_predictor_to_oracle_ratio', float('nan')):.2f}", "",
              "Agreement of the model's cost with the simulator's over the planner's first-iteration candidates:", "",
              "| horizon | rank correlation | top-k overlap | regret |", "| --- | --- | --- | --- |"]
    for t, s in result["cost_agreement"]["by_horizon"].items():
        lines.append(f"| {t} | {s['rank_correlation']:.3f} | {s['top_k_overlap']:.3f} | {s['regret']:.3g} |")
    ceiling = result["cost_agreement"].get("true_frames")
    if ceiling:
        lines.append(f"| {ceiling['horizon']}, true frames encoded (a perfect predictor) | "
                     f"{ceiling['rank_correlation']:.3f} | {ceiling['top_k_overlap']:.3f} | {ceiling['regret']:.3g} |")
    pred = result.get("prediction_error")
    if pred:
        lines += ["", "Open-loop latent prediction error from the episode starts (one random token sequence each):", "",
                  "| steps ahead | latent MSE | MSE of 'nothing moves' | ratio |", "| --- | --- | --- | --- |"]
        for row in zip(pred["steps_ahead"], pred["latent_mse"], pred["copy_start_mse"], pred["relative"]):
            lines.append("| %d | %.4g | %.4g | %.3f |" % row)
        held = result.get("prediction_error_held_actions")
        if held:
            lines += ["", "The same with one raw action held over each token: ratio " +
                      ", ".join(f"{r:.3f}" for r in held["relative"])]
    return "\n".join(lines) + "\n"


@hydra.main(config_path=CONF, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except DinoWMError as err:
        log.error("%s", err)
        sys.exit(2)


if __name__ == "__main__":
    main()
