"""The PushT-gap tools: horizons clipped to the budget, the horizon-summed cost, the simulator as
a model env, the cost-agreement diagnostics and the diagnosis recipe."""
import json
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from dinowm_rl.envs import make_env
from dinowm_rl.errors import ConfigError
from dinowm_rl.evaluation.closed_loop import MPCController
from dinowm_rl.evaluation.diagnosis import cost_agreement, prior_candidates, rank_correlation, true_frame_agreement
from dinowm_rl.model_env import GoalDistanceReward
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.icem import ICEMPlanner
from dinowm_rl.planners.oracle import OracleConfig, SimulatorCEM
from dinowm_rl.simulator_env import SimulatorModelEnv
from helpers import DINOWM_ONLY, load_recipe, tiny_config


def _point_sim(**kwargs):
    return SimulatorModelEnv(lambda: make_env("point", render_size=8), frameskip=2, **kwargs)


class _HorizonRecorder(SequencePlanner):
    """A planner that records the horizon of every plan it is asked for and plans zeros."""

    def __init__(self, env, horizon):
        super().__init__(env, planning_horizon=horizon)
        self.seen = []

    def plan(self, state):
        self.seen.append(self.planning_horizon)
        return torch.zeros(*state.batch_size, self.planning_horizon, *self.action_spec.shape)


@pytest.mark.parametrize("clip, expected", [(True, [4, 4, 3, 2, 1]), (False, [4] * 5)])
def test_plans_never_look_past_the_budget_and_the_horizon_is_restored(clip, expected):
    sim = _point_sim()
    planner = _HorizonRecorder(sim, horizon=4)
    envs = SerialEnv(2, lambda: make_env("point", render_size=8))
    goal = TensorDict({"state": torch.tensor([[0.3, 0.0], [0.0, 0.3]])}, batch_size=[2])
    MPCController(sim, horizon_to_budget=clip).run(envs, torch.zeros(2, 2), goal, 5, planner)
    envs.close()
    assert planner.seen == expected
    assert planner.planning_horizon == 4


def test_horizon_sum_rewards_every_step_and_final_telescopes():
    visual = torch.tensor([[[[2.0]], [[1.0]]]])  # (B=1, H=2, P=1, E=1); the latest frame is index 1
    args = (visual, torch.zeros(1, 2, 1), torch.tensor([[2]]), torch.zeros(1, 1, 1), torch.zeros(1, 1))
    r_final, d = GoalDistanceReward(0.0, "final")(*args, torch.tensor([[4.0]]))
    r_sum, d_sum = GoalDistanceReward(0.0, "horizon_sum")(*args, torch.tensor([[4.0]]))
    assert d.item() == d_sum.item() == 1.0
    assert r_final.item() == 3.0 and r_sum.item() == -1.0
    with pytest.raises(ValueError, match="planning_cost"):
        GoalDistanceReward(0.0, "mean")


def test_simulator_model_env_specs_and_costs():
    sim = _point_sim()
    check_env_specs(sim)
    state = sim.make_state(torch.zeros(1, 2), torch.tensor([[0.2, 0.0]]))
    toward, away = torch.tensor([[[[1.0, 0.0, 1.0, 0.0]] * 2]]), torch.tensor([[[[-1.0, 0.0, -1.0, 0.0]] * 2]])
    from dinowm_rl.evaluation.diagnosis import candidate_costs

    costs = candidate_costs(sim, state, torch.cat([toward, away], dim=1))
    assert costs[0, 0] < costs[0, 1]
    summed = candidate_costs(_point_sim(planning_cost="horizon_sum"), state, torch.cat([toward, away], dim=1))
    assert summed[0, 0] < summed[0, 1] and summed[0, 1] > 0  # summed distances are positive


def test_simulator_model_env_in_worker_processes_reaches_the_same_states():
    """``workers=2``: two spawned processes share the rows; costs equal one process's, bit for bit."""
    from functools import partial

    from dinowm_rl.evaluation.diagnosis import candidate_costs

    point = partial(make_env, "point", render_size=8)
    state = SimulatorModelEnv(point, frameskip=2).make_state(torch.zeros(2, 2), torch.tensor([[0.2, 0.0], [0, -0.3]]))
    actions = torch.randn(2, 8, 3, 4, generator=torch.Generator().manual_seed(0))  # 2 episodes x 8 candidates x 3 tokens
    one, two = SimulatorModelEnv(point, frameskip=2), SimulatorModelEnv(point, frameskip=2, workers=2)
    try:
        torch.testing.assert_close(candidate_costs(two, state, actions), candidate_costs(one, state, actions),
                                   rtol=0, atol=0)
        assert two.rollout_pool._executor is not None  # the rows did go to the workers
    finally:
        one.close(), two.close()


def test_rank_correlation_is_one_for_the_simulator_as_its_own_model():
    sim, reference = _point_sim(), _point_sim()
    state = sim.make_state(torch.zeros(3, 2), torch.tensor([[0.2, 0.0], [0.0, -0.2], [-0.1, 0.1]]))
    cands = prior_candidates(sim.action_spec, 3, 24, 3, torch.Generator().manual_seed(1), std=0.05)
    out = cost_agreement(sim, state, reference, state.clone(), cands, top_k=5)
    assert out["rank_correlation"] == pytest.approx(1.0) and out["top_k_overlap"] == 1.0 and out["regret"] == 0.0
    # a model whose cost is the reverse ranks every candidate the wrong way round
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, 1]) == -1.0
    assert math.isnan(rank_correlation([1, 1, 1], [1, 2, 3]))


class _ProprioCost:
    """A model env whose cost is the squared proprio distance to the goal; on `point` the proprio
    is the position, so the cost is monotone in the true one (``sign=-1``: reversed)."""

    def __init__(self, action_spec, sign=1.0):
        self.action_spec, self.sign = action_spec, sign

    def initial_state(self, observed, goal):
        d = self.sign * ((observed["proprio"] - goal["proprio"]) ** 2).sum(-1, keepdim=True)
        return TensorDict({"goal_distance": d}, batch_size=observed.batch_size)


def test_true_frame_agreement_is_one_for_a_cost_monotone_in_the_true_one():
    import numpy as np

    from dinowm_rl.evaluation.protocol import EvalEpisode

    sim = _point_sim()
    env = make_env("point", render_size=8)
    episodes = []
    for i, (start, goal) in enumerate([([0.0, 0.0], [0.2, 0.0]), ([0.1, -0.1], [-0.1, 0.1]), ([0.0, 0.2], [0.0, 0.0])]):
        env.set_state(np.array(goal, dtype=np.float32))
        obs = env._observation()
        episodes.append(EvalEpisode(i, -1, -1, np.array(start, dtype=np.float32), np.array(goal, dtype=np.float32),
                                    obs["pixels"].numpy(), obs["proprio"].numpy()))
    kwargs = dict(n_candidates=16, horizon=2, top_k=4, parallel=2, seed=0)
    make = lambda: make_env("point", render_size=8)  # noqa: E731
    out = true_frame_agreement(_ProprioCost(sim.action_spec), make, sim.to_env_actions, episodes, **kwargs)
    # float32 proprio against float64 states: near-equal distances may swap, nothing more
    assert out["rank_correlation"] > 0.99 and out["top_k_overlap"] >= 0.9 and out["regret"] < 1e-3
    assert [r["episode"] for r in out["episodes"]] == [0, 1, 2]
    reversed_ = true_frame_agreement(_ProprioCost(sim.action_spec, -1.0), make, sim.to_env_actions, episodes, **kwargs)
    assert reversed_["rank_correlation"] < -0.99 and reversed_["regret"] > 0


def test_icem_warm_start_survives_a_shrinking_horizon():
    sim = _point_sim()
    planner = ICEMPlanner(sim, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
    state = sim.make_state(torch.zeros(1, 2), torch.tensor([[0.2, 0.0]]))
    planner.plan_actions(state, 1)
    for horizon in (2, 1):  # the budget's last plans
        planner.planning_horizon = horizon
        assert planner.plan_actions(state, 1).shape == (1, 1, 4)


def test_oracle_horizon_sum_cost_sums_state_costs_over_tokens():
    final = SimulatorCEM(lambda: make_env("point", render_size=8), OracleConfig(num_candidates=4, top_k=2))
    summed = SimulatorCEM(lambda: make_env("point", render_size=8),
                          OracleConfig(num_candidates=4, top_k=2, cost="horizon_sum"))
    start, goal = torch.zeros(2).numpy(), torch.tensor([0.2, 0.0]).numpy()
    actions = torch.tensor([[[[1.0, 0.0]], [[0.0, 0.0]]]]).double().numpy()  # (n=1, T=2, f=1, a)
    states = final.rollout_states(start, actions)
    assert states.shape[:2] == (1, 2)
    assert summed.costs(start, goal, actions)[0] > final.costs(start, goal, actions)[0] > 0
    final.close(), summed.close()


def test_diagnose_recipe_end_to_end_on_tiny_sizes(tmp_path):
    load_recipe("dinowm").run(tiny_config(tmp_path, "env=point", "stages=[generate,encode,train]"))
    result = load_recipe("diagnose").run(tiny_config(tmp_path, "env=point"))
    written = json.loads((tmp_path / "run" / "diagnosis" / "diagnosis.json").read_text())
    assert set(written["rows"]) == {"model", "perfect_predictor", "oracle_same_planner", "random", "do_nothing"}
    assert result["rows"]["perfect_predictor"]["uses_simulator_state"] is True
    ratio = result["perfect_predictor_to_oracle_ratio"]  # nan (null in the file) when the oracle never succeeds
    assert (math.isnan(ratio) and written["perfect_predictor_to_oracle_ratio"] is None) or ratio >= 0
    assert written["n_episodes"] == 2 and set(written["cost_agreement"]["by_horizon"]) == {"1", "2"}
    ceiling = written["cost_agreement"]["true_frames"]  # the encoder's own ceiling, on the same candidates
    assert ceiling["horizon"] == 2 and len(ceiling["episodes"]) == 2 and -1 <= ceiling["rank_correlation"] <= 1
    assert result["rows"]["oracle_same_planner"]["uses_simulator_state"] is True
    pred = written["prediction_error"]
    assert pred["steps_ahead"][0] == 1 and len(pred["latent_mse"]) == len(pred["steps_ahead"]) >= 2
    assert all(v >= 0 for v in pred["latent_mse"]) and pred["n_episodes"] == 2
    held = written["prediction_error_held_actions"]
    assert held["steps_ahead"] == pred["steps_ahead"] and held["latent_mse"] != pred["latent_mse"]
    assert "| oracle_same_planner |" in (tmp_path / "run" / "diagnosis" / "diagnosis.md").read_text()
    assert "| perfect_predictor |" in (tmp_path / "run" / "diagnosis" / "diagnosis.md").read_text()


def test_diagnose_can_skip_the_perfect_predictor_row(tmp_path):
    load_recipe("dinowm").run(tiny_config(tmp_path, "env=point", "stages=[generate,encode,train]"))
    result = load_recipe("diagnose").run(tiny_config(tmp_path, "env=point", "eval.perfect_predictor=false"))
    assert "perfect_predictor" not in result["rows"] and math.isnan(result["perfect_predictor_to_oracle_ratio"])
    assert "| perfect_predictor |" not in (tmp_path / "run" / "diagnosis" / "diagnosis.md").read_text()


def test_diagnose_plans_a_pixel_baseline_on_true_frames_through_its_own_latent(tmp_path):
    """The baselines have no frame latents: their perfect-predictor row scores the true frames
    with their own initial_state (encoder and latent distance to the goal)."""
    sizes = ["env=point", "model=dreamerv3", "model.depth=4", "model.stages=2", "model.rnn_hidden_dim=16",
             "model.hidden_dim=16", "model.categoricals=4", "model.classes=4", "eval.video_episodes=0"]
    load_recipe("dinowm").run(tiny_config(tmp_path, *sizes, "stages=[generate,train]", drop=DINOWM_ONLY))
    result = load_recipe("diagnose").run(tiny_config(tmp_path, *sizes, drop=DINOWM_ONLY))
    assert result["rows"]["perfect_predictor"]["uses_simulator_state"] is True
    episodes = result["episodes"]["perfect_predictor"]
    assert len(episodes) == 2 and all(e["final_latent_distance"] >= 0 for e in episodes)
    assert result["prediction_error"] is None  # no frame latents to compare


def test_diagnose_without_a_checkpoint_says_how_to_train(tmp_path):
    from dinowm_rl.errors import CheckpointError

    with pytest.raises(CheckpointError, match="train it first"):
        load_recipe("diagnose").run(tiny_config(tmp_path, "env=point"))


@pytest.mark.parametrize("override, message", [("env.name=nope", "nope"), ("+env.nope=1", "env.nope"),
                                               ("+planner.nope=1", "planner.nope")])
def test_diagnose_names_a_bad_choice_before_the_missing_checkpoint(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        load_recipe("diagnose").run(tiny_config(tmp_path, "env=point", override))


def test_planner_oracle_plans_in_the_simulator_and_says_so(tmp_path):
    recipe = load_recipe("dinowm")
    recipe.run(tiny_config(tmp_path, "env=point", "stages=[generate,encode,train]"))
    model = recipe.run(tiny_config(tmp_path, "env=point", "stages=[evaluate]", "eval.oracle=false",
                                   "eval.random_baseline=false", "eval.video_episodes=0"))
    oracle = recipe.run(tiny_config(tmp_path, "env=point", "stages=[evaluate]", "planner=oracle", "eval.oracle=false",
                                    "eval.random_baseline=false", "eval.video_episodes=0"))
    assert oracle["planner"] == "oracle" and oracle["planner_uses_simulator_state"] is True
    assert model["planner_uses_simulator_state"] is False
    # the simulator's own cost brings the dot closer to its goal than the one-epoch model does
    assert oracle["planner_summary"]["mean_pos_dist"] < model["planner_summary"]["mean_pos_dist"]


def test_latest_visual_is_the_newest_frame_of_a_partly_filled_history():
    from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig

    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, depth=1, heads=2, dim_head=4, mlp_dim=16)
    env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
    visual = torch.randn(2, 2, 4, 8)  # two of three history slots filled
    state = env.make_state(visual, torch.zeros(2, 2, 4), torch.zeros(2, 1, 10), torch.zeros(2, 4, 8), torch.zeros(2, 4))
    assert torch.equal(DinoWMEnv.latest_visual(state), visual[:, 1])


def test_planning_on_true_frames_with_a_model_cost_reaches_the_goal():
    """SimulatorModelEnv with TrueFrameCost: the planner minimises a model's cost of true frames. A
    stand-in model whose cost is the squared position error (read from the rendered proprio) plans
    like the oracle, and its cost is the one reported in ``goal_distance``."""
    from torchrl.modules import CEMPlanner

    from dinowm_rl.envs import make_env
    from dinowm_rl.evaluation.diagnosis import TrueFrameCost
    from dinowm_rl.simulator_env import SimulatorModelEnv

    class PositionCost:
        def initial_state(self, observed, goal):
            return {"goal_distance": (observed["proprio"][:, :2] - goal["proprio"][:, :2]).pow(2).sum(-1, keepdim=True)}

    def make():
        return make_env("point", render_size=8)

    cost = TrueFrameCost(PositionCost(), make)
    sim = SimulatorModelEnv(make, frameskip=2, cost_fn=cost)
    start = sim.make_state(torch.zeros(1, 2), torch.tensor([[0.3, -0.2]]))
    assert start["goal_distance"].item() == pytest.approx(0.13, rel=1e-4)  # 0.3^2 + 0.2^2, from rendered proprio
    torch.manual_seed(0)
    planner = CEMPlanner(sim, planning_horizon=2, optim_steps=4, num_candidates=64, top_k=8)
    state = start
    for _ in range(4):
        state = sim.step(state.set("action", planner(state.clone())["action"]))["next"]
    assert state["goal_distance"].item() < 0.25 * start["goal_distance"].item()
    sim.close(), cost.close()


def test_held_candidates_repeat_one_raw_action_over_the_token():
    from torchrl.data import Bounded

    box = Bounded(-5 * torch.ones(10), 5 * torch.ones(10), (10,))
    held = prior_candidates(box, 2, 3, 4, torch.Generator().manual_seed(0), repeat=5)
    assert held.shape == (2, 3, 4, 10)
    per_raw_action = held.view(2, 3, 4, 5, 2)  # (..., frameskip, raw action dim), as the token is laid out
    assert torch.equal(per_raw_action, per_raw_action[..., :1, :].expand_as(per_raw_action))
    assert not torch.equal(held[..., 0, :], held[..., 1, :])  # tokens still differ from one another
    with pytest.raises(ValueError, match="repeat=3"):
        prior_candidates(box, 1, 1, 1, torch.Generator(), repeat=3)


def test_true_frame_cost_reuses_encoded_goals_with_the_same_costs(tmp_path):
    """The cached goal encodings give the costs of encoding every goal row afresh."""
    import numpy as np

    from dinowm_rl import pipeline
    from dinowm_rl.evaluation.diagnosis import TrueFrameCost
    from helpers import tiny_settings, train_tiny

    settings = tiny_settings(tmp_path, "env=point")
    train_tiny(settings)
    encoder = pipeline.build_encoder(settings)
    model, payload = pipeline.load_world_model(tmp_path / "run" / "checkpoints" / "last.pt", encoder=encoder)
    env = pipeline.make_eval_env(settings)
    model_env = pipeline.make_model_env(payload, model, encoder, env, settings, "cpu")
    cost = TrueFrameCost(model_env, lambda: pipeline.make_eval_env(settings))
    rng = np.random.default_rng(0)
    goals = np.repeat(rng.uniform(-0.5, 0.5, (2, 2)), 3, axis=0)  # two goals, three rows each
    states = rng.uniform(-0.5, 0.5, (6, 2))
    cached = cost(goals, states)
    fresh = model_env.initial_state(cost.observations(states), cost.observations(goals))["goal_distance"].reshape(-1)
    np.testing.assert_allclose(cached, fresh.double().numpy(), rtol=1e-5, atol=1e-6)
    assert len(cost._goals) == 2 and np.allclose(cost(goals, states), cached)  # the second call reuses them
    cost.close(), env.close()
