"""End to end on tiny sizes: generate, encode, train, plan with torchrl's CEMPlanner, write outputs."""
import json
import logging
from pathlib import Path

import pytest

from dinowm_rl.errors import ConfigError
from helpers import load_recipe, tiny_config

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "dinowm_pusht.py"


def _recipe():
    return load_recipe("dinowm_pusht")


def test_end_to_end_smoke_and_same_seed_same_results(tmp_path, monkeypatch):
    from dinowm_rl.envs import rollouts

    started = []  # the roll-out worker pools started, by their process count

    class CountedPool(rollouts.ProcessPoolExecutor):
        def __init__(self, workers, *args, **kwargs):
            started.append(workers)
            super().__init__(workers, *args, **kwargs)

    monkeypatch.setattr(rollouts, "ProcessPoolExecutor", CountedPool)
    recipe = _recipe()
    cfg = tiny_config(tmp_path, "eval.oracle_workers=2")  # the roll-out worker processes, which TINY turns off
    results = recipe.run(cfg)
    assert started == [2]
    out = Path(cfg.out_dir)
    saved = json.loads((out / "results.json").read_text())
    for key in ("success_rate", "random_success_rate", "do_nothing_success_rate", "oracle_success_rate", "n_episodes",
                "env", "encoder", "encoder_weights", "planner", "seed", "wall_time_s"):
        assert key in saved, key
    assert saved["n_episodes"] == 2 and saved["encoder_weights"] == "random:seed=0"
    assert saved["encoder_pretrained"] is False and "dinov2_vits14: UNTRAINED" in saved["encoder_note"]
    assert saved["oracle_summary"]["uses_simulator_state"] is True and len(saved["oracle_episodes"]) == 2
    assert (out / "planning.gif").stat().st_size > 0 and (out / "losses.png").stat().st_size > 0
    assert (out / "checkpoints" / "last.pt").exists()

    # Re-planning from the saved checkpoint with the same seed gives the same episodes and scores,
    # and the oracle in this process alone plans as its two worker processes did.
    again = recipe.run(tiny_config(tmp_path, "stages=[evaluate]"))
    assert again["episodes"] == results["episodes"] and again["oracle_episodes"] == results["oracle_episodes"]
    assert started == [2]  # the first run's oracle used its 2 worker processes, the second none
    # ... also from another out_dir, pointing eval.checkpoint at the saved model
    elsewhere = recipe.run(tiny_config(tmp_path, "stages=[evaluate]", f"out_dir={tmp_path}/other",
                                       f"eval.checkpoint={out}/checkpoints/last.pt", "eval.random_baseline=false",
                                       "eval.oracle_episodes=1"))
    assert elsewhere["episodes"] == results["episodes"]
    # eval.oracle_episodes=1: the oracle on the first episode only, the planner's figure on it beside
    assert results["oracle_n_episodes"] == 2 and elsewhere["oracle_n_episodes"] == 1
    assert [e["episode"] for e in elsewhere["oracle_episodes"]] == [results["oracle_episodes"][0]["episode"]]
    assert elsewhere["success_rate_on_oracle_episodes"] == float(results["episodes"][0]["success"])
    assert again["random_episodes"] == results["random_episodes"]


def test_visual_only_replans_the_same_episodes_as_a_run_with_alpha_zero(tmp_path):
    recipe = _recipe()
    fast = ["eval.oracle=false", "eval.random_baseline=false", "eval.video_episodes=0", "env.alpha=1"]
    results = recipe.run(tiny_config(tmp_path, *fast, "eval.visual_only=true"))
    assert results["visual_only_success_rate"] is not None and len(results["visual_only_episodes"]) == 2
    # the same checkpoint re-planned with env.alpha=0 is exactly the visual-only row
    no_proprio = recipe.run(tiny_config(tmp_path, *fast, "stages=[evaluate]", "env.alpha=0",
                                        f"out_dir={tmp_path}/alpha0",
                                        f"eval.checkpoint={tmp_path}/run/checkpoints/last.pt"))
    assert no_proprio["episodes"] == results["visual_only_episodes"]
    assert no_proprio["visual_only_success_rate"] is None  # off by default
    final = lambda episodes: [e["pos_dist"] for e in episodes]  # noqa: E731
    assert final(results["episodes"]) != final(results["visual_only_episodes"])  # without proprio it planned otherwise


def test_executing_several_actions_per_plan(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="dinowm")
    results = _recipe().run(tiny_config(tmp_path, "planner=cem_plan", "eval.actions_per_plan=2", "eval.random_baseline=false",
                                        "eval.video_episodes=0", "planner.warm_start=true"))
    assert results["planner"] == "cem_plan" and results["n_episodes"] == 2
    final = [r.getMessage() for r in caplog.records if "over 2 episodes; results in" in r.getMessage()]
    assert len(final) == 1 and "random not run [eval.random_baseline=false]" in final[0] and "nan" not in final[0]


@pytest.mark.parametrize(
    "override, key",
    [("train.epochs=-1", "train.epochs"), ("data.val_fraction=1.5", "data.val_fraction"),
     ("eval.precision=fp16", "eval.precision"), ("eval.budget=12", "eval.budget"),
     ("encoder.resolution=50", "encoder.resolution"), ("eval.actions_per_plan=2", "eval.actions_per_plan")],
)
def test_bad_config_values_name_the_key(tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _recipe().run(tiny_config(tmp_path, override))


def test_the_command_line_entry_point(tmp_path):
    """`python recipes/dinowm_pusht.py ...` itself: hydra, the allocator re-exec, exit codes, no
    progress bars with progress=false (part of TINY), one file mode for every output."""
    import os
    import stat
    import subprocess
    import sys

    from helpers import TINY

    args = [sys.executable, str(RECIPE), *TINY, f"out_dir={tmp_path}/run", f"data.dir={tmp_path}/data",
            "eval.n_episodes=2", "eval.parallel=1"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    out = tmp_path / "run"
    saved = json.loads((out / "results.json").read_text())
    assert saved["n_episodes"] == 2 and saved["malloc_tuned"] is True
    final = [line for line in (done.stdout + done.stderr).splitlines() if "over 2 episodes; results in" in line]
    assert len(final) == 1 and "random" in final[0] and "nan" not in final[0]
    for bar in ("plan (", "random actions", "train epoch", "collect pusht", "encode dinov2", "%|"):
        assert bar not in done.stderr, bar
    umask = os.umask(0)
    os.umask(umask)
    modes = {name: stat.S_IMODE((out / name).stat().st_mode)
             for name in ("results.json", "planning.gif", "losses.png", "checkpoints/last.pt",
                          "checkpoints/world_model.safetensors", "checkpoints/world_model.json")}
    assert modes == {name: 0o666 & ~umask for name in modes}

    # a bad value fails before torch is imported (dinowm_rl/command_line.py): one line, exit code 2
    bad = subprocess.run([*args, "train.batch_size=0"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    assert "train.batch_size" in bad.stdout + bad.stderr and "Traceback" not in bad.stdout + bad.stderr


def test_medium_preset_runs_end_to_end_on_tiny_sizes(tmp_path):
    """preset=medium composes with the recipe: pixel latents, scale normalisation, the cosine lr."""
    import torch
    from hydra import compose, initialize_config_dir

    from helpers import CONF

    tiny = ["preset=medium", "progress=false", "env.render_size=28", "encoder.resolution=28", "encoder.grid=4",
            "encoder.blur=2", "data.n_episodes=6", "data.steps=30", "data.workers=1", "model.depth=1",
            "model.heads=2", "model.dim_head=8", "model.mlp_dim=32", "train.epochs=2", "train.batch_size=8",
            "train.max_steps_per_epoch=3", "train.val_max_batches=2", "planner.num_candidates=8",
            "planner.top_k=2", "planner.optim_steps=2", "planner.horizon=2", "eval.n_episodes=2", "eval.budget=10",
            "eval.parallel=2", "eval.video_episodes=0", "eval.oracle=false",
            f"out_dir={tmp_path}/run", f"data.dir={tmp_path}/data"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=tiny)
    results = _recipe().run(cfg)
    assert results["preset"] == "medium" and "PushT only" in results["preset_note"]
    assert results["encoder"] == "pixels" and results["n_episodes"] == 2
    saved = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert saved["train_config"]["lr_schedule"] == "cosine" and saved["global_step"] == 6
    assert (saved["config"]["model_options"]["latent_norm"], saved["config"]["model_options"]["proprio_loss_weight"]) == \
        ("scale", 1.0)


def test_results_say_in_words_whether_the_encoder_was_pretrained_untrained_or_weight_free():
    """results.json's encoder_note names the planned-on encoder's weights, whatever preset_note says."""
    import dataclasses

    from dinowm_rl.encoders import make_encoder

    untrained = make_encoder("resnet18", resolution=32, weights="random", seed=3).info
    assert untrained.weights_note() == ("resnet18: UNTRAINED weights (random:seed=3); its latents carry no "
                               "pre-trained features")
    assert make_encoder("pixels", resolution=32, grid=4).info.weights_note() == "pixels: no weights (a fixed transform of the frame)"
    loaded = dataclasses.replace(untrained, weights_id="/weights/resnet18-f37072fd.pth")
    assert loaded.weights_note() == "resnet18: pre-trained weights (/weights/resnet18-f37072fd.pth)"
