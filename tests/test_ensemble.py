"""EnsembleModelEnv: candidates scored by several world models at once (train.ensemble)."""
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from dinowm_rl import DinoWMEnv, DinoWorldModel
from dinowm_rl.ensemble_env import EnsembleModelEnv
from dinowm_rl.planners.base import rollout_returns


def _member(cfg, seed, box=3.0):
    torch.manual_seed(seed)
    return DinoWMEnv(DinoWorldModel(cfg).eval(), -box * torch.ones(cfg.action_dim), box * torch.ones(cfg.action_dim))


def _states(members, b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    p, e = 4, 8
    visual, proprio = torch.randn(b, 1, p, e, generator=g), torch.randn(b, 1, 2, generator=g)
    goal_visual, goal_proprio = torch.randn(b, p, e, generator=g), torch.randn(b, 2, generator=g)
    return [m.make_state(visual, proprio, torch.zeros(b, 0, 4), goal_visual, goal_proprio) for m in members]


def _final_distances(member, state, actions):
    """Each candidate's final goal distance in one member: start distance minus its telescoped return."""
    return state["goal_distance"] - rollout_returns(member, state, actions)  # (B, N)


def test_specs_and_combined_cost_is_the_mean_of_normalised_member_distances(tiny_wm_config):
    members = [_member(tiny_wm_config, 0), _member(tiny_wm_config, 1)]
    env = EnsembleModelEnv(members)
    check_env_specs(env)
    states = _states(members)
    state = env.from_members(states)
    torch.testing.assert_close(state["goal_distance"], torch.ones(2, 1))  # every plan starts from 1
    actions = torch.randn(2, 6, 3, 4, generator=torch.Generator().manual_seed(1))
    normalised = torch.stack([_final_distances(m, s, actions) / s["goal_distance"] for m, s in zip(members, states)])
    assert not torch.allclose(normalised[0], normalised[1])  # the members disagree, so the mean is a real test
    torch.testing.assert_close(rollout_returns(env, state, actions), 1 - normalised.mean(0), atol=1e-5, rtol=0)

    pessimistic = EnsembleModelEnv(members, pessimism=2.0)
    start = pessimistic.from_members(states)
    torch.testing.assert_close(start["goal_distance"], torch.ones(2, 1))  # no disagreement yet
    expected = 1 - (normalised.mean(0) + 2.0 * normalised.std(0))
    torch.testing.assert_close(rollout_returns(pessimistic, start, actions), expected, atol=1e-5, rtol=0)


def test_horizon_sum_adds_the_combined_distance_after_every_step(tiny_wm_config):
    members = [_member(tiny_wm_config, 0), _member(tiny_wm_config, 1)]
    env = EnsembleModelEnv(members, planning_cost="horizon_sum")
    state = env.from_members(_states(members))
    distances, total = [], 0.0
    for action in torch.randn(3, 2, 4).unbind(0):  # three steps by hand
        step = env.step(state.clone().set("action", action))["next"]
        total = total + step["reward"]
        distances.append(step["goal_distance"])
        state = step
    torch.testing.assert_close(total, -sum(distances))
    assert not torch.allclose(distances[0], distances[-1])


def test_an_ensemble_of_one_model_ranks_candidates_as_that_model(tiny_wm_config):
    member = _member(tiny_wm_config, 0)
    (state,) = _states([member])
    actions = torch.randn(2, 16, 3, 4, generator=torch.Generator().manual_seed(2))
    alone = rollout_returns(member, state, actions)
    for pessimism in (0.0, 1.0):  # identical members never disagree
        env = EnsembleModelEnv([member, member], pessimism=pessimism)
        together = rollout_returns(env, env.from_members([state, state]), actions)
        assert torch.equal(together.argsort(-1), alone.argsort(-1))
        torch.testing.assert_close(together, alone / state["goal_distance"], atol=1e-5, rtol=1e-5)


def test_bad_ensembles_are_refused(tiny_wm_config):
    with pytest.raises(ValueError, match="at least 2"):
        EnsembleModelEnv([_member(tiny_wm_config, 0)])
    with pytest.raises(ValueError, match="member 1 has another action box"):
        EnsembleModelEnv([_member(tiny_wm_config, 0), _member(tiny_wm_config, 1, box=2.0)])
    with pytest.raises(ValueError, match="pessimism"):
        EnsembleModelEnv([_member(tiny_wm_config, 0)] * 2, pessimism=-1.0)


def test_the_recipe_trains_plans_with_and_reloads_an_ensemble(tmp_path):
    from dinowm_rl import pipeline
    from dinowm_rl.errors import ConfigError
    from helpers import load_recipe, tiny_config

    recipe = load_recipe("dinowm_pusht")
    fast = ["eval.oracle=false", "eval.random_baseline=false", "eval.video_episodes=0", "train.ensemble=2"]
    results = recipe.run(tiny_config(tmp_path, *fast, "eval.visual_only=true", "env.alpha=1"))
    assert len(results["visual_only_episodes"]) == 2  # the ensemble re-planned with env.alpha=0
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    member = pipeline.member_checkpoint(ckpt, 1)
    assert member.is_file() and results["ensemble"] == 2 and results["ensemble_pessimism"] == 0.0
    first, second = (pipeline.load_world_model(p)[0].state_dict() for p in (ckpt, member))
    assert any(not torch.equal(first[k], second[k]) for k in first)  # its own seed: another model
    assert (tmp_path / "run" / "logs" / "train-member1").is_dir()
    # re-planned from the saved members: the same episodes
    again = recipe.run(tiny_config(tmp_path, *fast, "stages=[evaluate]"))
    assert again["episodes"] == results["episodes"]
    # a member that was never trained is named before any work
    with pytest.raises(ConfigError, match="member 2 is missing"):
        recipe.run(tiny_config(tmp_path, *fast[:-1], "train.ensemble=3", "stages=[evaluate]"))
    with pytest.raises(ConfigError, match="diagnoses one world model"):
        load_recipe("diagnose").run(tiny_config(tmp_path, *fast, "stages=[evaluate]"))


def test_resuming_with_a_larger_ensemble_adds_members_and_keeps_the_trained_ones(tmp_path):
    from dinowm_rl import pipeline
    from helpers import load_recipe, tiny_config

    recipe = load_recipe("dinowm_pusht")
    fast = ["eval.oracle=false", "eval.random_baseline=false", "eval.video_episodes=0"]
    recipe.run(tiny_config(tmp_path, *fast, "stages=[generate,encode,train]"))
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    before = pipeline.load_world_model(ckpt)[0].state_dict()
    assert not pipeline.member_checkpoint(ckpt, 1).exists()
    results = recipe.run(tiny_config(tmp_path, *fast, "stages=[train,evaluate]", "train.resume=true",
                                     "train.ensemble=2"))
    after = pipeline.load_world_model(ckpt)[0].state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # member 0 was complete: untouched
    assert pipeline.member_checkpoint(ckpt, 1).is_file() and results["ensemble"] == 2
