import pytest
import torch
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig


def _env(cfg, **kw):
    torch.manual_seed(0)
    return DinoWMEnv(DinoWorldModel(cfg).eval(), -3 * torch.ones(cfg.action_dim), 3 * torch.ones(cfg.action_dim), **kw)


def test_check_env_specs(tiny_wm_config):
    check_env_specs(_env(tiny_wm_config))


def test_history_fills_then_slides_and_reward_telescopes(tiny_wm_config):
    env = _env(tiny_wm_config)
    b, p, e = 2, 4, 8
    state = env.make_state(torch.randn(b, 1, p, e), torch.randn(b, 1, 2), torch.zeros(b, 0, 4),
                           torch.randn(b, p, e), torch.randn(b, 2))
    first = state["visual_history"][:, 0].clone()
    d0 = state["goal_distance"].clone()
    actions = torch.randn(b, 5, 4)
    roll = env.rollout(5, policy=lambda td: td.set("action", actions[:, td["history_len"].new_zeros(()).item()]),
                       tensordict=state, auto_reset=False, break_when_any_done=False)
    assert roll["next", "history_len"][:, :, 0].tolist() == [[2, 3, 3, 3, 3]] * b
    # after two predictions the window is full; the third pushes the first observed frame out
    torch.testing.assert_close(roll["next", "visual_history"][:, 1, 0], first)
    assert not torch.allclose(roll["next", "visual_history"][:, 2, 0], first)
    total = roll["next", "reward"].sum(1)
    torch.testing.assert_close(total, d0 - roll["next", "goal_distance"][:, -1], atol=1e-5, rtol=0)


class ShiftModel(DinoWorldModel):
    """Toy dynamics with a known optimum: the latent moves by the mean of the action token."""

    def predict_next(self, visual, proprio_emb, action):
        shift = action[:, -1].view(action.shape[0], -1, 2).mean(1)  # (B, 2)
        nxt = visual[:, -1].clone()
        nxt[..., :2] += shift[:, None]
        return nxt, proprio_emb[:, -1]


def test_torchrl_cem_reduces_latent_distance_on_toy_model():
    cfg = WorldModelConfig(emb_dim=2, num_patches=1, history=1, action_dim=4, proprio_dim=2, depth=1, heads=1,
                           dim_head=2, mlp_dim=4)
    env = DinoWMEnv(ShiftModel(cfg), -torch.ones(4), torch.ones(4), alpha=0.0)
    goal = torch.tensor([[[1.2, -0.8]]])
    state = env.make_state(torch.zeros(1, 1, 1, 2), torch.zeros(1, 1, 2), torch.zeros(1, 0, 4), goal, torch.zeros(1, 2))
    torch.manual_seed(0)
    # horizon 1: each plan greedily minimises the next distance, so every MPC step must improve
    planner = CEMPlanner(env, planning_horizon=1, optim_steps=8, num_candidates=128, top_k=12)
    distances = [state["goal_distance"].item()]
    for _ in range(6):  # MPC: plan, apply the first action in the model, replan
        action = planner(state.clone())["action"]
        state = env.step(state.set("action", action))["next"]
        distances.append(state["goal_distance"].item())
    assert distances[-1] < 0.01 * distances[0]
    assert all(b <= a + 0.01 * distances[0] for a, b in zip(distances, distances[1:]))


def test_unknown_precision_is_rejected(tiny_wm_config):
    with pytest.raises(ValueError, match="precision"):
        _env(tiny_wm_config, precision="fp8")


def test_plan_cem_is_torchrl_cem_plus_its_whole_plan():
    from dinowm_rl.planners.cem import PlanCEMPlanner

    cfg = WorldModelConfig(emb_dim=2, num_patches=1, history=1, action_dim=4, proprio_dim=2, depth=1, heads=1,
                           dim_head=2, mlp_dim=4)
    env = DinoWMEnv(ShiftModel(cfg), -torch.ones(4), torch.ones(4), alpha=0.0)
    goal = torch.tensor([[[1.5, -1.0]], [[-0.5, 0.5]]])
    state = env.make_state(torch.zeros(2, 1, 1, 2), torch.zeros(2, 1, 2), torch.zeros(2, 0, 4), goal, torch.zeros(2, 2))
    args = dict(planning_horizon=3, optim_steps=6, num_candidates=64, top_k=8)
    torch.manual_seed(1)
    torchrl_cem = CEMPlanner(env, **args)
    reference = [torchrl_cem(state.clone())["action"] for _ in range(2)]
    torch.manual_seed(1)
    planner = PlanCEMPlanner(env, **args)  # warm_start=False: every plan starts from mean 0 / std 1
    ours = [planner(state.clone())["action"] for _ in range(2)]
    torch.testing.assert_close(ours, reference)  # same draws, same first actions, plan after plan
    ours = ours[-1]
    assert planner.last_plan.shape == (2, 3, 4)
    torch.testing.assert_close(planner.last_plan[:, 0], ours)
    # executing the whole plan open loop in the model brings the latent near each goal
    for t in range(3):
        state = env.step(state.set("action", planner.last_plan[:, t]))["next"]
    assert (state["goal_distance"] < 0.05).all()


def test_registry_cem_is_torchrl_cem_planner_itself(tiny_wm_config):
    from dinowm_rl.errors import ConfigError
    from dinowm_rl.planners import make_planner

    env = _env(tiny_wm_config)
    planner = make_planner("cem", env, {"horizon": 2, "num_candidates": 8, "top_k": 2, "optim_steps": 1})
    assert type(planner) is CEMPlanner
    assert (planner.planning_horizon, planner.num_candidates, planner.top_k, planner.optim_steps) == (2, 8, 2, 1)
    with pytest.raises(ConfigError, match="planner.top_k"):
        make_planner("cem", env, {"top_k": 1})


def test_shared_history_is_computed_once_and_changes_nothing(tiny_wm_config):
    """Candidates that share their oldest frames (as planners produce) get the same rollout
    through the shared-prefix path as through one independent forward each."""
    from dinowm_rl.model_env import LatentTransition

    env = _env(tiny_wm_config)
    b, p, e = 2, 4, 8
    state = env.make_state(torch.randn(b, 3, p, e), torch.randn(b, 3, 2), torch.randn(b, 2, 4),
                           torch.randn(b, p, e), torch.randn(b, 2))
    cands = state.unsqueeze(-1).expand(b, 6).clone()  # (episodes, candidates), as CEMPlanner builds
    actions = torch.randn(b, 6, 4, 4)
    transition = env.transition
    assert LatentTransition._shared_prefix(*(cands[k] for k in ("visual_history", "proprio_history",
                                                                 "action_history", "history_len"))) == 2
    calls = []
    original = transition.world_model.predict_next_shared
    transition.world_model.predict_next_shared = lambda *a, **k: calls.append(k["shared"]) or original(*a, **k)
    fast = cands.clone()
    slow = cands.reshape(-1).clone()  # one batch dim: nothing is treated as shared
    for t in range(4):
        fast = env.step(fast.set("action", actions[..., t, :]))["next"]
        slow = env.step(slow.set("action", actions[..., t, :].reshape(-1, 4)))["next"]
    assert calls == [2, 1]  # frames shared at steps 1 and 2, none once predictions fill the window
    torch.testing.assert_close(fast["visual_history"].reshape(-1, 3, p, e), slow["visual_history"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast["goal_distance"].reshape(-1, 1), slow["goal_distance"], atol=1e-5, rtol=1e-5)


def test_goal_distance_reads_each_rows_newest_frame_for_equal_and_mixed_history_lengths():
    from dinowm_rl.model_env import GoalDistanceReward

    visual = torch.arange(2 * 3, dtype=torch.float32).reshape(2, 3, 1, 1)  # row b, slot h -> 3b + h
    proprio, goal_v, goal_p = torch.zeros(2, 3, 1), torch.zeros(2, 1, 1), torch.zeros(2, 1)
    reward = GoalDistanceReward(alpha=0.0)
    _, same = reward(visual, proprio, torch.tensor([[2], [2]]), goal_v, goal_p, torch.zeros(2, 1))
    _, mixed = reward(visual, proprio, torch.tensor([[1], [3]]), goal_v, goal_p, torch.zeros(2, 1))
    assert same.flatten().tolist() == [1.0, 16.0]  # slots 1 and 4, squared
    assert mixed.flatten().tolist() == [0.0, 25.0]  # slots 0 and 5
