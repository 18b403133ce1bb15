"""Evaluation goal sources (random, explore), evaluation-only env options, per-env preset files,
chamfer headline figures and the binomial intervals in results.json."""
import json

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from dinowm_rl import pipeline
from dinowm_rl.envs import ENVS, make_env
from dinowm_rl.envs.base import goal_verdict, to_numpy
from dinowm_rl.envs.point import PointEnv
from dinowm_rl.errors import ConfigError
from dinowm_rl.evaluation.protocol import draw_eval_episodes
from dinowm_rl.evaluation.runner import summarize
from dinowm_rl.evaluation.stats import wilson_interval
from helpers import CONF, load_recipe, tiny_config, tiny_settings


class PairedPointEnv(PointEnv):
    """Point whose evaluation pairs put the goal exactly opposite the start (a constrained pair)."""

    def sample_episode(self, rng):
        start = self.sample_state(rng)
        return start, -start


class ChamferPointEnv(PointEnv):
    """Point reported by a chamfer-style distance, to check the chamfer headline figures."""

    metric = "chamfer"

    def score(self, goal_state, state):
        dist = np.linalg.norm(to_numpy(goal_state) - to_numpy(state), axis=-1)
        return goal_verdict(dist < self.success_threshold, chamfer_dist=dist)


@pytest.fixture
def extra_envs(monkeypatch):
    monkeypatch.setattr(ENVS, "_entries", dict(ENVS._entries))  # the entries leave with the test
    ENVS.add("paired_point", PairedPointEnv)
    ENVS.add("chamfer_point", ChamferPointEnv)


def test_random_goals_follow_the_envs_sample_episode(extra_envs):
    env = make_env("paired_point", render_size=16, seed=0)
    episodes = draw_eval_episodes("random", env, 4, seed=3)
    for ep in episodes:
        np.testing.assert_allclose(ep.goal_state, -ep.start_state, atol=1e-6)
    again = draw_eval_episodes("random", env, 4, seed=3)
    assert all(np.array_equal(a.goal_pixels, b.goal_pixels) for a, b in zip(episodes, again))


def test_explored_goals_are_where_the_explorer_gets_in_goal_offset_steps():
    env = make_env("point", render_size=16, seed=0)
    episodes = draw_eval_episodes("explore", env, 3, seed=5, goal_offset=4)
    for ep in episodes:
        # the explorer moves at most action_max per coordinate per step, and does move
        step = np.abs(ep.goal_state - ep.start_state)
        assert np.all(step <= 4 * env.action_max + 1e-6) and step.max() > 0
        assert env.score(ep.goal_state, ep.start_state)["pos_dist"] > 0
    again = draw_eval_episodes("explore", env, 3, seed=5, goal_offset=4)
    assert all(np.array_equal(a.goal_state, b.goal_state) for a, b in zip(episodes, again))
    other = draw_eval_episodes("explore", env, 3, seed=6, goal_offset=4)
    assert not np.array_equal(other[0].goal_state, episodes[0].goal_state)


def test_eval_options_change_only_the_evaluation_env(tmp_path):
    settings = tiny_settings(tmp_path, "env=point", "+env.eval_options={success_threshold: 0.5}")
    pipeline.preflight(settings)
    assert pipeline.make_eval_env(settings).success_threshold == 0.5
    assert pipeline.dataset_spec(settings).env_options["success_threshold"] == 0.1  # training data: unchanged
    assert make_env("point", **pipeline.dataset_spec(settings).env_options).success_threshold == 0.1


@pytest.mark.parametrize("options, key", [("{bogus: 1}", "env.eval_options.bogus"),
                                          ("{success_threshold: -1}", "success_threshold")])
def test_bad_eval_options_are_refused_before_any_work(tmp_path, options, key):
    settings = tiny_settings(tmp_path, "env=point", f"+env.eval_options={options}")
    with pytest.raises(ConfigError, match=key):
        pipeline.preflight(settings)
    assert not (tmp_path / "data").exists() and not (tmp_path / "run").exists()


def test_env_preset_files_apply_after_the_preset(tmp_path):
    (tmp_path / "env_preset").mkdir()
    (tmp_path / "env_preset" / "point_quick.yaml").write_text("# @package _global_\ndata: {n_episodes: 123}\n")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        search = f"hydra.searchpath=[file://{tmp_path}]"
        assert compose("config", overrides=[search, "env=point"]).data.n_episodes == 123
        assert compose("config", overrides=[search, "env=wall"]).data.n_episodes == 200  # wall_quick's own
        assert compose("config", overrides=[search, "env=point", "data.n_episodes=7"]).data.n_episodes == 7


def test_wilson_interval_brackets_the_rate():
    assert wilson_interval(0, 20)[0] == 0.0 and 0.1 < wilson_interval(0, 20)[1] < 0.2
    low, high = wilson_interval(10, 20)
    assert low < 0.5 < high and abs((0.5 - low) - (high - 0.5)) < 1e-9
    assert summarize([{"success": True}, {"success": False}])["success_rate_ci95"] == list(wilson_interval(1, 2))


def test_chamfer_envs_report_chamfer_distances_beside_random_and_do_nothing(tmp_path, extra_envs):
    cfg = tiny_config(tmp_path, "env=point", "env.name=chamfer_point", "eval.video_episodes=0")
    results = load_recipe("dinowm").run(cfg)
    assert results["metric"] == "chamfer"
    for key in ("chamfer_distance", "random_chamfer_distance", "do_nothing_chamfer_distance", "oracle_chamfer_distance"):
        assert np.isfinite(results[key]), key
    assert results["chamfer_distance"] == pytest.approx(np.mean([e["chamfer_dist"] for e in results["episodes"]]))
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["random_chamfer_distance"] == pytest.approx(results["random_chamfer_distance"])
    lo, hi = saved["success_rate_ci95"]
    assert lo <= saved["success_rate"] <= hi
