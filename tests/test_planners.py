"""The planner seam: SequencePlanner (plans, first actions, warm starts), our CEM, planner configs."""
import doctest
import importlib
import weakref

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.modules import CEMPlanner

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
from dinowm_rl.errors import ConfigError, UnknownNameError
from dinowm_rl.planners import (PLANNERS, CEMConfig, PlanCEMConfig, PlanCEMPlanner, SequencePlanner, make_planner,
                                planner_config)
from dinowm_rl.planners.base import rollout_returns
from dinowm_rl.planning_env import PlanningEnvBase
from toy_planning import TargetEnv, cost, states, target


class RandomShooting(SequencePlanner):
    """The seam in a few lines: the best of N Gaussian sequences around the initial plan."""

    def __init__(self, env, planning_horizon, num_candidates=64, warm_start=False):
        super().__init__(env, planning_horizon, warm_start=warm_start)
        self.num_candidates = num_candidates

    def plan(self, state):
        k_dim = len(state.batch_size)
        self.seen_initial = self.initial_plan(state)  # kept for the tests
        center = self.seen_initial.unsqueeze(k_dim)  # (*B, 1, T, A)
        candidates = self.action_spec.project(center + torch.randn(*center.shape[:k_dim], self.num_candidates,
                                                                   *center.shape[k_dim + 1:]))
        best = self.score(state, candidates).argmax(k_dim)  # (*B,)
        return candidates.gather(k_dim, best[..., None, None, None].expand_as(center)).squeeze(k_dim)


def test_sequence_planner_plans_and_acts_like_a_torchrl_planner():
    torch.manual_seed(0)
    planner = RandomShooting(TargetEnv(), planning_horizon=4)
    out = planner(states(3))
    assert planner.last_plan.shape == (3, 4, 2)
    torch.testing.assert_close(out["action"], planner.last_plan[:, 0])
    assert planner.executed == 1
    # score: the summed model reward of each candidate sequence, here minus its cost
    torch.testing.assert_close(planner.score(states(3), planner.last_plan[:, None])[:, 0],
                               -cost(planner.last_plan, states(3)))


class EndsAt(nn.Module):
    """A clock that is ``done`` from the step where it reaches each row's ``end``; it remembers the
    clocks it made (weakly) and, at every step, how many of them were still alive."""

    def __init__(self):
        super().__init__()
        self.made, self.most_alive = [], 0

    def forward(self, t, end, action):
        self.most_alive = max(self.most_alive, sum(ref() is not None for ref in self.made))
        new_t = t + 1
        self.made.append(weakref.ref(new_t))
        done = new_t >= end
        return new_t, -(action - target(t)).pow(2).sum(-1, keepdim=True), done, done.clone()


class EndingEnv(PlanningEnvBase):
    def __init__(self):
        super().__init__(TensorDictModule(EndsAt(), ["t", "end", "action"], ["t", "reward", "done", "terminated"]),
                         batch_size=torch.Size([]))
        self.observation_spec = Composite(t=Unbounded((1,)), end=Unbounded((1,)), shape=())
        self.action_spec = TargetEnv().action_spec
        self.reward_spec = Unbounded((1,))


def rollout_reference(env, state, actions):
    """The returns as TorchRL's CEMPlanner computes them: ``env.rollout`` of every candidate, then
    the rewards after each one's first ``done`` masked."""
    from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

    batch, n = state.batch_size, actions.shape[len(state.batch_size)]
    steps = iter(range(actions.shape[len(batch) + 1]))
    rollout = env.rollout(actions.shape[len(batch) + 1], policy=lambda td: td.set("action", actions[..., next(steps), :]),
                          auto_reset=False, tensordict=state.unsqueeze(-1).expand(*batch, n).clone(),
                          break_when_any_done=False)
    rewards = _mask_post_done_reward(rollout, ("next", "reward"), _planning_done_keys(env), time_dim=len(batch) + 1)
    return rewards.sum(len(batch) + 1).reshape(*batch, n)


def test_rollout_returns_are_env_rollouts_returns_and_ignore_rewards_after_done():
    torch.manual_seed(0)
    env = EndingEnv()
    state = TensorDict({"t": torch.zeros(3, 1), "end": torch.tensor([[2.0], [4.0], [9.0]])}, [3])
    actions = torch.rand(3, 5, 4, 2) * 4 - 2  # (B, N, T, A)
    returns = rollout_returns(env, state, actions)
    assert torch.equal(returns, rollout_reference(env, state, actions))
    # row 0 is done at its 2nd step, row 1 at its 4th (the last), row 2 never: each counts its rewards up to there
    per_step = -(actions - target(torch.arange(4.0).view(1, 1, 4, 1))).pow(2).sum(-1)  # (B, N, T)
    for row, counted in enumerate((2, 4, 4)):
        torch.testing.assert_close(returns[row], per_step[row, :, :counted].sum(-1))


@pytest.mark.parametrize("observed", [1, 3])  # a history still filling, a full one (the window shifts)
def test_rollout_returns_match_env_rollout_on_the_world_model_bit_for_bit(observed):
    torch.manual_seed(0)
    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, depth=2, heads=2, dim_head=4, mlp_dim=16, action_dim=4)
    env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(4), torch.ones(4))
    state = env.make_state(torch.randn(2, observed, 4, 8), torch.randn(2, observed, cfg.proprio_dim),
                           torch.rand(2, observed - 1, 4), torch.randn(2, 4, 8), torch.randn(2, cfg.proprio_dim))
    actions = torch.rand(2, 6, 5, 4) * 2 - 1
    with torch.no_grad():
        assert torch.equal(rollout_returns(env, state, actions), rollout_reference(env, state, actions))


def test_rollout_returns_keep_one_state_alive_where_env_rollout_keeps_every_steps():
    """What bounds planning memory: TorchRL's rollout stacks the T steps' states (CEMPlanner's
    copies); our planners' scoring keeps only the current one while the next is computed."""
    env = EndingEnv()
    counter = env.world_model.module  # EndsAt: counts the states it made that are still alive
    state = TensorDict({"t": torch.zeros(2, 1), "end": torch.full((2, 1), 99.0)}, [2])
    actions = torch.zeros(2, 3, 6, 2)
    rollout_returns(env, state, actions)
    assert counter.most_alive == 1  # only the current state
    counter.made, counter.most_alive = [], 0
    rollout_reference(env, state, actions)
    assert counter.most_alive == 5  # env.rollout: every earlier step's state, 5 when the 6th is computed


def test_plan_actions_returns_the_first_k_actions_of_the_plan():
    torch.manual_seed(0)
    planner = RandomShooting(TargetEnv(), planning_horizon=4)
    actions = planner.plan_actions(states(2, 3), 3)
    assert actions.shape == (2, 3, 3, 2) and planner.executed == 3
    torch.testing.assert_close(actions, planner.last_plan[..., :3, :])
    with pytest.raises(ValueError, match="k must be in"):
        planner.plan_actions(states(2), 5)


def test_warm_start_shifts_the_previous_plan_by_the_executed_actions():
    torch.manual_seed(0)
    planner = RandomShooting(TargetEnv(), planning_horizon=4, warm_start=True)
    planner.plan_actions(states(2), 3)
    assert (planner.seen_initial == 0).all()  # the first plan starts cold
    previous = planner.last_plan
    planner(states(2))  # executed 3: one action and the zero padding are left
    torch.testing.assert_close(planner.seen_initial, torch.cat([previous[:, 3:], torch.zeros(2, 3, 2)], 1))
    previous = planner.last_plan
    planner.advance(1)  # this call's action plus one more
    planner(states(2))
    torch.testing.assert_close(planner.seen_initial, torch.cat([previous[:, 2:], torch.zeros(2, 2, 2)], 1))

    previous = planner.last_plan
    is_init = TensorDict({"t": torch.zeros(2, 1), "is_init": torch.tensor([[True], [False]])}, [2])
    planner(is_init)  # a new episode in row 0 only
    assert (planner.seen_initial[0] == 0).all()
    torch.testing.assert_close(planner.seen_initial[1], torch.cat([previous[1, 1:], torch.zeros(1, 2)]))

    planner(states(3))  # a new batch shape starts cold
    assert (planner.seen_initial == 0).all()
    planner(states(3))
    planner.reset()
    assert planner.last_plan is None
    planner(states(3))
    assert (planner.seen_initial == 0).all()


def test_without_warm_start_every_plan_starts_cold():
    planner = RandomShooting(TargetEnv(), planning_horizon=4)
    for _ in range(2):
        planner(states(2))
        assert (planner.seen_initial == 0).all()


@pytest.mark.parametrize("batch", [(), (2, 3)])
def test_cem_first_action_is_torchrl_cems(batch):
    env = TargetEnv()
    args = dict(planning_horizon=3, optim_steps=4, num_candidates=32, top_k=5)
    state = states(*batch, t=1.0)
    torch.manual_seed(3)
    reference = CEMPlanner(env, **args)(state.clone())["action"]
    torch.manual_seed(3)
    planner = PlanCEMPlanner(env, **args)
    torch.testing.assert_close(planner(state.clone())["action"], reference)
    assert planner.last_plan.shape == (*batch, 3, 2)


def test_cem_init_std_scales_the_first_candidates_and_still_converges():
    class Recording(PlanCEMPlanner):
        def score(self, state, actions):
            self.seen.append(actions.clone())
            return super().score(state, actions)

    env, state = TargetEnv(), states(3, t=0.2)  # a target near 0: few candidates reach the box's bounds
    drawn = {}
    for init_std in (1.0, 0.25):
        torch.manual_seed(4)
        planner = Recording(env, planning_horizon=2, optim_steps=1, num_candidates=64, top_k=8, init_std=init_std)
        planner.seen = []
        planner(state.clone())
        drawn[init_std] = planner.seen[0]
    # the same draws, a quarter of the spread (inside the box both are the unprojected mean 0 + std * noise)
    inside = drawn[1.0].abs() < 1.0
    assert inside.float().mean() > 0.5
    torch.testing.assert_close(drawn[0.25][inside], 0.25 * drawn[1.0][inside])
    torch.manual_seed(0)
    planner = PlanCEMPlanner(env, planning_horizon=3, optim_steps=10, num_candidates=200, top_k=20, init_std=0.5)
    planner(states(4, t=2.0))
    assert (cost(planner.last_plan, states(4, t=2.0)) < 0.01).all()


def test_cem_converges_to_the_target_on_the_toy_model():
    torch.manual_seed(0)
    planner = PlanCEMPlanner(TargetEnv(), planning_horizon=3, optim_steps=10, num_candidates=200, top_k=20)
    state = states(4, t=2.0)
    action = planner(state)["action"]
    torch.testing.assert_close(action, target(state["t"]), atol=0.05, rtol=0)
    assert (cost(planner.last_plan, state) < 0.01).all()


def test_warm_start_lowers_the_cost_at_equal_iterations():
    """MPC on the toy: plan with few iterations, execute one action, replan. A warm start keeps
    refining the same sequence, so its plans cost less than cold ones with the same budget
    (about 25% less here: the std restarts at 1 and the padded last step starts from zero)."""
    env = TargetEnv()
    mean_costs = {}
    for warm in (False, True):
        torch.manual_seed(0)
        planner = PlanCEMPlanner(env, planning_horizon=4, optim_steps=2, num_candidates=32, top_k=4, warm_start=warm)
        state, costs = states(16), []
        for _ in range(8):
            planner(state)
            costs.append(cost(planner.last_plan, state).mean())
            state = TensorDict({"t": state["t"] + 1}, state.batch_size)  # the first action is executed
        mean_costs[warm] = torch.stack(costs[2:]).mean()  # once the warm start has a plan to start from
    assert mean_costs[True] < 0.8 * mean_costs[False]


def test_registry_entries_expose_their_config_and_whether_they_return_plans():
    assert PLANNERS.get("cem").config is CEMConfig and not PLANNERS.get("cem").returns_plan
    assert PLANNERS.get("cem_plan").config is PlanCEMConfig and PLANNERS.get("cem_plan").returns_plan
    env = TargetEnv()
    assert type(make_planner("cem", env, {"top_k": 4})) is CEMPlanner  # torchrl's class itself
    planner = make_planner("cem_plan", env, PlanCEMConfig(horizon=2, num_candidates=8, top_k=2, warm_start=True))
    assert isinstance(planner, SequencePlanner) and planner.warm_start
    assert (planner.planning_horizon, planner.num_candidates, planner.top_k, planner.optim_steps) == (2, 8, 2, 30)
    assert CEMConfig() == CEMConfig(horizon=5, num_candidates=300, top_k=30, optim_steps=30)
    with pytest.raises(ConfigError, match="planner.warm_start"):  # cem has no warm start
        make_planner("cem", env, PlanCEMConfig())


@pytest.mark.parametrize(
    "name, options, message",
    [
        ("cem", {"horizon": 0}, r"'planner\.horizon' must be > 0, got 0"),
        ("cem", {"horizon": 2.5}, r"'planner\.horizon' must be an integer"),
        ("cem", {"horizon": True}, r"'planner\.horizon' must be an integer"),
        ("cem", {"num_candidates": 1}, r"'planner\.num_candidates' must be >= 2"),
        ("cem", {"top_k": 1}, r"'planner\.top_k' must be in \[2, planner\.num_candidates=300\], got 1"),
        ("cem", {"num_candidates": 10, "top_k": 11}, r"'planner\.top_k' .*\[2, planner\.num_candidates=10\]"),
        ("cem", {"optim_steps": 0}, r"'planner\.optim_steps' must be > 0"),
        ("cem_plan", {"top_k": 1}, r"planner\.top_k"),
        ("cem_plan", {"warm_start": "yes"}, r"'planner\.warm_start' must be true or false, got 'yes'"),
        ("cem_plan", {"init_std": 0.0}, r"'planner\.init_std' must be > 0, got 0"),
        ("cem", {"precision": "fp32"}, r"unknown option planner\.precision for planner=cem; known: planner\.horizon, "
                                       r"planner\.num_candidates, planner\.top_k, planner\.optim_steps$"),
        ("cem", {"warm_start": True}, r"unknown option planner\.warm_start"),
    ],
)
def test_bad_planner_options_name_the_key_and_the_allowed_values(name, options, message):
    with pytest.raises(ConfigError, match=message):
        planner_config(name, options)  # no env needed


def test_planner_config_returns_the_validated_dataclass():
    assert planner_config("cem_plan", {"horizon": 3, "warm_start": True}) == PlanCEMConfig(horizon=3, warm_start=True)
    with pytest.raises(UnknownNameError, match="known planners: cem, cem_plan, gd, icem, mppi"):
        planner_config("no_such_planner", {})


@pytest.mark.parametrize("name", ["dinowm_rl.planners.base", "dinowm_rl.planners.cem", "dinowm_rl.planners.registry"])
def test_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
