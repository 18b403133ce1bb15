"""model=tdmpc2, the TD-MPC2-style baseline: its loss trains, its model env is a valid TorchRL env,
CEM lowers its latent distance to a goal, and its checkpoint alone rebuilds it for planning."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from dinowm_rl.models.registry import MODELS, ModelDims
from dinowm_rl.models.tdmpc2 import TdMpc2Env, TdMpc2WorldModel
from dinowm_rl.errors import ConfigError
from helpers import DINOWM_ONLY, adam_steps, load_recipe, tiny_config


def tiny_model(seed=0):
    torch.manual_seed(seed)
    return TdMpc2WorldModel(frame_size=28, proprio_dim=2, action_dim=4, latent_dim=16, simnorm_dim=4, channels=4,
                            mlp_dim=32)


def test_training_steps_reduce_the_consistency_loss():
    model = tiny_model()
    g = torch.Generator().manual_seed(1)
    pixels = torch.randint(0, 256, (8, 3, 28, 28, 3), dtype=torch.uint8, generator=g)
    proprio, action = torch.randn(8, 3, 2, generator=g), torch.randn(8, 2, 4, generator=g)
    first = model.loss(pixels, proprio, action)["loss"].item()
    adam_steps(model, lambda: model.loss(pixels, proprio, action), 30, lr=3e-3)
    assert model.loss(pixels, proprio, action)["loss"].item() < 0.5 * first


def test_anti_collapse_terms_keep_the_encoder_from_collapsing_to_a_constant():
    """Reward-free consistency alone is minimised by a constant encoder: on a fixed batch its
    latents' spread falls towards 0; VICReg's variance and covariance terms keep it up."""
    g = torch.Generator().manual_seed(1)
    pixels = torch.randint(0, 256, (16, 3, 28, 28, 3), dtype=torch.uint8, generator=g)
    proprio, action = torch.randn(16, 3, 2, generator=g), torch.randn(16, 2, 4, generator=g)

    def spread_after_training(variance_weight, covariance_weight):
        torch.manual_seed(0)
        model = TdMpc2WorldModel(frame_size=28, proprio_dim=2, action_dim=4, latent_dim=16, simnorm_dim=4,
                                 channels=4, mlp_dim=32, variance_weight=variance_weight,
                                 variance_target=0.1, covariance_weight=covariance_weight)
        start = model.loss(pixels, proprio, action)["latent_spread"].item()
        adam_steps(model, lambda: model.loss(pixels, proprio, action), 60, lr=3e-3)
        return start, model.loss(pixels, proprio, action)

    start, plain = spread_after_training(0.0, 0.0)
    assert plain["latent_spread"] < 0.2 * start  # the collapse the terms are there for
    _, kept = spread_after_training(1.0, 1.0)
    assert kept["latent_spread"] > start and kept["latent_spread"] > 0.08
    assert kept["variance_loss"] < 0.2 * plain["variance_loss"]


def test_the_covariance_term_ignores_pairs_within_one_simplex():
    model = TdMpc2WorldModel(frame_size=28, proprio_dim=2, action_dim=4, latent_dim=8, simnorm_dim=4, channels=4,
                             mlp_dim=8)
    g = torch.Generator().manual_seed(0)
    one_hot = torch.eye(4)[torch.randint(0, 4, (64,), generator=g)]  # simplex 1 varies, simplex 2 is fixed
    z = torch.cat([one_hot, torch.full((64, 4), 0.25)], -1)
    variance, covariance = model.anti_collapse_terms(z)
    assert covariance.item() == pytest.approx(0.0, abs=1e-9)  # only within-simplex covariance exists
    assert variance.item() == pytest.approx(0.5 * 0.1, abs=1e-3)  # the 4 constant dims miss the 0.1 target
    z_copy = torch.cat([one_hot, one_hot], -1)  # the second simplex duplicates the first: redundant
    assert model.anti_collapse_terms(z_copy)[1].item() > 0.01


def test_model_env_passes_check_env_specs():
    check_env_specs(TdMpc2Env(tiny_model(), observer=None, low=-torch.ones(4), high=torch.ones(4)))


def test_cem_lowers_the_latent_distance_to_a_reachable_goal():
    model = tiny_model().eval()
    env = TdMpc2Env(model, observer=None, low=-torch.ones(4), high=torch.ones(4))
    with torch.no_grad():
        start = model.encode(torch.randint(0, 256, (1, 28, 28, 3), dtype=torch.uint8), torch.zeros(1, 2))
        goal = start
        for a in (0.8, -0.6, 0.9):  # a goal three known tokens away
            goal = model.next(goal, torch.full((1, 4), a))
    state = env.state_from_latents(start, goal)
    planner = CEMPlanner(env, planning_horizon=3, optim_steps=6, num_candidates=64, top_k=8)
    torch.manual_seed(0)
    with torch.no_grad():
        state_after = state.clone()
        for _ in range(3):  # MPC: plan, execute the first token in the model, replan
            action = planner(state_after.clone())["action"]
            state_after = env.step(state_after.clone().set("action", action))["next"].select(*state.keys())
    assert state_after["goal_distance"].item() < 0.5 * state["goal_distance"].item()


def test_options_are_checked():
    with pytest.raises(ConfigError, match="model.latent_dim"):
        MODELS.get("tdmpc2").options(latent_dim=10, simnorm_dim=4)


def test_trains_and_plans_through_the_recipe_and_rebuilds_from_its_checkpoint(tmp_path):
    recipe = load_recipe("dinowm")
    overrides = ["env=point", "model=tdmpc2", "model.latent_dim=16", "model.simnorm_dim=4", "model.channels=4",
                 "model.mlp_dim=16", "eval.video_episodes=0"]
    results = recipe.run(tiny_config(tmp_path, *overrides, drop=DINOWM_ONLY))
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert payload["model_name"] == "tdmpc2" and payload["world_model_config"]["latent_dim"] == 16
    assert "latent_spread" in payload["epoch_log"][-1] or "val_latent_spread" in payload["epoch_log"][-1]
    assert not (tmp_path / "data" / "latents").exists()  # a pixel model: nothing encoded with DINOv2
    assert results["n_episodes"] == 2 and 0 <= results["success_rate"] <= 1
    again = recipe.run(tiny_config(tmp_path, *overrides, "stages=[evaluate]", drop=DINOWM_ONLY))
    assert again["episodes"] == results["episodes"]


def test_model_batches_are_pixels(tmp_path):
    """The entry reads pixel windows: frames (B, H+1, S, S, 3) uint8."""
    entry = MODELS.get("tdmpc2")
    assert entry.inputs == "pixels"
    model = entry.build(entry.options(latent_dim=16, simnorm_dim=4, channels=4, mlp_dim=16),
                        ModelDims(frame_shape=(28, 28, 3), action_dim=4, proprio_dim=2), history=2)
    batch = TensorDict({"frames": torch.zeros(2, 3, 28, 28, 3, dtype=torch.uint8), "proprio": torch.zeros(2, 3, 2),
                        "action": torch.zeros(2, 2, 4)}, batch_size=[2])
    assert entry.loss(model, batch)["loss"].ndim == 0


def test_baseline_comparison_writes_models_by_envs_with_the_reference_rows(tmp_path, monkeypatch):
    from helpers import TINY

    recipe = load_recipe("baseline_comparison")
    overrides = [*TINY, "eval.video_episodes=0", f"out_dir={tmp_path}/cmp", f"data.dir={tmp_path}/data"]
    rows = recipe.run(["dinowm", "tdmpc2"], ["point"], overrides)
    assert [r["row"] for r in rows] == ["dinowm", "tdmpc2", "random actions", "do nothing", "oracle (simulator state)"]
    assert all(0 <= r["point"] <= 1 for r in rows)
    table = (tmp_path / "cmp" / "baseline_comparison.md").read_text()
    assert "point (2 eps)" in table and "| tdmpc2 | 1 |" in table  # the epochs its checkpoint trained
    assert (tmp_path / "cmp" / "point" / "tdmpc2" / "results.json").is_file()
    assert (tmp_path / "data-point").is_dir()  # one dataset per env, shared by the models

    # Run again (a table stopped and restarted): finished cells are read back, not re-run; a
    # changed evaluation setting re-plans from the checkpoints without retraining.
    stages = []
    real_run = recipe.run_recipe
    monkeypatch.setattr(recipe, "run_recipe", lambda cfg: stages.append(list(cfg.stages)) or real_run(cfg))
    assert recipe.run(["dinowm", "tdmpc2"], ["point"], overrides) == rows and stages == []
    partial = recipe.run(["dinowm", "tdmpc2", "iris"], ["point"], overrides, finished_only=True)
    assert stages == [] and partial[:2] == rows[:2]  # nothing run; the iris cell was never run: "-"
    assert partial[2]["row"] == "iris" and partial[2].get("point") is None
    assert "| iris | - | - |" in (tmp_path / "cmp" / "baseline_comparison.md").read_text()
    # tables filled by separate calls: dinowm's cell ran first (with the reference rows), and
    # still counts as finished when another model comes first; tdmpc2's ran without them
    swapped = recipe.run(["tdmpc2", "dinowm"], ["point"], overrides, finished_only=True)
    assert stages == [] and swapped[1] == rows[0] and swapped[0].get("point") is None
    assert recipe.run(["dinowm", "tdmpc2"], ["point"], [*overrides, "planner.optim_steps=3"])
    assert stages == [["evaluate"], ["evaluate"]]
    # a training setting changed: both cells retrain, their earlier checkpoints kept aside
    assert recipe.run(["dinowm", "tdmpc2"], ["point"], [*overrides, "train.max_steps_per_epoch=2"])
    assert len(stages) == 4 and all("train" in s for s in stages[2:])
    assert (tmp_path / "cmp" / "point" / "tdmpc2" / "checkpoints.stale" / "last.pt").is_file()


def test_baseline_comparison_refuses_an_unknown_model_naming_the_registered_ones(tmp_path):
    from dinowm_rl.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="dreamerv3, iris, tdmpc2"):
        load_recipe("baseline_comparison").run(["planet"], ["point"], [f"out_dir={tmp_path}/cmp"])
    assert not (tmp_path / "cmp").exists()
