"""Each seam exercised through the real recipe by a second, tiny implementation:
a toy env (`point`), a toy model (`toy_mean_latent`), a toy planner, and a config error per group."""
import json

import pytest
import torch

import toy_model  # noqa: F401  (registers the toy model in MODELS)
from dinowm_rl.errors import ConfigError
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.registry import PLANNERS, PlannerEntry
from helpers import DINOWM_ONLY, load_recipe, tiny_config



def _recipe():
    return load_recipe("dinowm")


class RandomShooting(SequencePlanner):
    """Toy planner: the best of ``samples`` random plans, by the model env's summed reward."""

    def __init__(self, env, horizon: int, samples: int):
        super().__init__(env, horizon)
        self.samples = samples

    def plan(self, state):
        batch, a = state.batch_size, self.action_spec.shape[-1]
        actions = self.env.action_spec.project(torch.randn(*batch, self.samples, self.planning_horizon, a))
        best = self.score(state, actions).argmax(-1)  # (*B,)
        return actions[torch.arange(batch.numel()).view(batch), best]


if "toy_shooting" not in PLANNERS:
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class ShootingConfig:
        horizon: int = 2
        samples: int = 16

    PLANNERS.add("toy_shooting", PlannerEntry(ShootingConfig, lambda env, c: RandomShooting(env, c.horizon, c.samples),
                                              returns_plan=True))


@pytest.fixture
def extra_conf(tmp_path):
    """A config folder on Hydra's search path with the toy model's and planner's group files."""
    root = tmp_path / "conf_extra"
    (root / "model").mkdir(parents=True)
    (root / "planner").mkdir()
    (root / "model" / "toy_mean_latent.yaml").write_text("name: toy_mean_latent\nhistory: 2\nwidth: 16\n")
    (root / "planner" / "toy_shooting.yaml").write_text("name: toy_shooting\nhorizon: 2\nsamples: 16\n")
    return f"hydra.searchpath=[file://{root}]"


def test_toy_env_collects_trains_and_plans_through_the_recipe(tmp_path):
    results = _recipe().run(tiny_config(tmp_path, "env=point", "eval.video_episodes=0"))
    assert results["env"] == "point" and results["goal_source"] == "random" and results["n_episodes"] == 2
    assert 0.0 <= results["success_rate"] <= 1.0 and "do_nothing_success_rate" in results
    assert all(ep["source_episode"] == -1 and "pos_dist" in ep for ep in results["episodes"])
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["sizes"]["dataset_episodes"] == 6


def test_toy_model_trains_through_the_trainer_and_plans_through_the_closed_loop(tmp_path, extra_conf):
    overrides = [extra_conf, "model=toy_mean_latent", "eval.video_episodes=0"]
    cfg = tiny_config(tmp_path, *overrides, drop=DINOWM_ONLY)
    assert "depth" not in cfg.model  # the preset sizes DINO-WM only (model_preset/dinowm_quick.yaml)
    results = _recipe().run(cfg)
    payload = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert payload["model_name"] == "toy_mean_latent" and payload["world_model_config"]["width"] == 16
    assert results["n_episodes"] == 2 and all("final_latent_distance" in ep for ep in results["episodes"])
    # the checkpoint alone rebuilds the toy model for planning (stages=[evaluate])
    again = _recipe().run(tiny_config(tmp_path, *overrides, "stages=[evaluate]", drop=DINOWM_ONLY))
    assert again["episodes"] == results["episodes"]


def test_toy_planner_plans_through_the_recipe(tmp_path, extra_conf):
    results = _recipe().run(tiny_config(tmp_path, extra_conf, "planner=toy_shooting", "eval.actions_per_plan=2",
                                        "eval.video_episodes=0", "eval.random_baseline=false"))
    assert results["planner"] == "toy_shooting" and results["n_episodes"] == 2


@pytest.mark.parametrize("override, key", [
    ("+env.bogus=1", "env.bogus"),
    ("+encoder.bogus=1", "encoder.bogus"),
    ("+model.bogus=1", "model.bogus"),
    ("+planner.bogus=1", "planner.bogus"),
    ("+preset.bogus=1", "preset.bogus"),
    ("env.frameskip=0", "env.frameskip"),
    ("encoder.batch_size=0", "encoder.batch_size"),
    ("model.depth=0", "model.depth"),
    ("planner.num_candidates=0", "planner.num_candidates"),
    ("env=point", None),  # sanity: a valid group change passes validation
])
def test_a_config_error_per_group_names_its_key(tmp_path, override, key):
    from dinowm_rl import pipeline
    from dinowm_rl.config import validate_config

    cfg = tiny_config(tmp_path, override)
    if key is None:
        pipeline.preflight(validate_config(cfg))
        return
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        pipeline.preflight(validate_config(cfg))
    assert not (tmp_path / "data").exists()  # nothing was generated before the check


def test_planner_comparison_rows_plan_with_the_options_planner_name_gets_on_that_env_and_preset():
    rows = load_recipe("planner_comparison").rows
    sizes = {"horizon": 3, "num_candidates": 96, "top_k": 10, "optim_steps": 5}
    pusht = {label: planner for label, _, planner in rows(sizes, "pusht", "quick")}
    point = {label: planner for label, _, planner in rows(sizes, "point", "quick")}
    assert pusht["iCEM (MPC)"]["population_decay"] == 1.0 and pusht["iCEM (MPC)"]["warm_start"] is False
    assert pusht["MPPI (MPC)"]["warm_start"] is False and pusht["MPPI (MPC)"]["top_k"] == 10
    assert "population_decay" not in point["iCEM (MPC)"] and "temperature" not in point["MPPI (MPC)"]
    assert pusht["MPC (torchrl CEM)"] == point["MPC (torchrl CEM)"] == {"name": "cem", **sizes}


def test_planner_comparison_recipe_writes_the_table(tmp_path):
    """recipes/planner_comparison.py: every row on the same episodes, Markdown + CSV written."""
    table = load_recipe("planner_comparison").run(tiny_config(tmp_path, "env=point", "eval.n_episodes=2"))
    rows = [r["row"] for r in table]
    assert rows[:3] == ["CEM (open loop)", "GD (open loop)", "MPC (torchrl CEM)"] and "do nothing" in rows
    assert any(r.startswith("oracle") for r in rows) and all(r["n_episodes"] == 2 for r in table)
    md = (tmp_path / "run" / "planner_comparison.md").read_text()
    assert "| iCEM (MPC) |" in md and "| MPPI (MPC) |" in md
    assert (tmp_path / "run" / "planner_comparison.csv").read_text().startswith("row,planner,mode,success_rate")
    flops = {r["row"]: r["flops_per_episode"] for r in table}
    assert all(flops[r] > 0 for r in rows[:6]) and flops["do nothing"] is None and "GFLOP per episode" in md
    # MPC replans after each of the 2 budget tokens; open loop plans once: more FLOPs per episode
    assert flops["MPC (torchrl CEM)"] > flops["CEM (open loop)"]
    # every planner row against the MPC CEM row, paired over the same episodes
    by_row = {r["row"]: r for r in table}
    assert by_row["MPC (torchrl CEM)"]["versus_reference"] == "reference" and "minus MPC CEM, paired" in md
    for name in rows[:6]:
        if name != "MPC (torchrl CEM)":
            paired, row = by_row[name]["minus_reference"], by_row[name]
            assert paired["n_pairs"] == 2
            assert paired["difference"] == row["success_rate"] - by_row["MPC (torchrl CEM)"]["success_rate"]
