"""iCEM and MPPI planners on a toy model env with a known optimum; their configs and registry entries."""
import dataclasses
import doctest
import importlib
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ModelBasedEnvBase

from dinowm_rl.errors import ConfigError
from dinowm_rl.planners import PlanCEMPlanner, SequencePlanner
from dinowm_rl.planners.icem import ICEMConfig, ICEMPlanner, colored_noise, population_sizes
from dinowm_rl.planners.mppi import MPPIConfig, MPPIPlanner, mppi_weights
from dinowm_rl.planners.registry import PLANNERS, make_planner, planner_config
from helpers import planner_yaml

CONF = Path(__file__).resolve().parents[1] / "recipes" / "conf" / "planner"


def target(t: torch.Tensor, offset: float = 0.0) -> torch.Tensor:
    """The best action at time ``t`` ``(*B, 1) -> (*B, 2)``: a different one every step."""
    return 0.8 * torch.cat([torch.sin(t), torch.cos(t)], -1) + offset


class Track(nn.Module):
    def __init__(self, scale: float, offset: float):
        super().__init__()
        self.scale, self.offset = scale, offset

    def forward(self, t, action):
        return t + 1, -self.scale * (action - target(t, self.offset)).pow(2).sum(-1, keepdim=True)


class ToyEnv(ModelBasedEnvBase):
    """State: a clock ``t``; reward ``-scale * ||action - target(t)||^2``; actions in ``[-1, 1]^2``.

    ``offset`` moves the target (3: outside the box, so the optimum sits on the bound)."""

    def __init__(self, scale: float = 1.0, offset: float = 0.0):
        module = TensorDictModule(Track(scale, offset), ["t", "action"], ["t", "reward"])
        super().__init__(module, batch_size=torch.Size([]))
        self.observation_spec = Composite(t=Unbounded((1,)), shape=())
        self.action_spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict=None, **kwargs):
        return TensorDict({"t": torch.zeros(1)}, [])


def states(*batch, t=0.0):
    return TensorDict({"t": torch.full((*batch, 1), float(t))}, list(batch))


def cost(plan: torch.Tensor, state, offset: float = 0.0) -> torch.Tensor:
    """``sum_t ||plan_t - target||^2`` per batch row: what the planners minimise."""
    times = state["t"].unsqueeze(-2) + torch.arange(plan.shape[-2]).view(-1, 1)  # (*B, T, 1)
    return (plan - target(times, offset)).pow(2).sum((-1, -2))


def random_cost(state, horizon=3, n=4096):
    torch.manual_seed(123)
    plans = torch.rand(n, *state.batch_size, horizon, 2) * 2 - 1
    return cost(plans, state).mean()


SMALL = dict(planning_horizon=3, optim_steps=8, num_candidates=100)


def icem(env, **kw):
    return ICEMPlanner(env, **{**SMALL, "top_k": 10, **kw})


def mppi(env, **kw):
    return MPPIPlanner(env, **{**SMALL, "optim_steps": 12, "temperature": 0.3, "noise_std": 0.3, **kw})


# -- the toy optimum ------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [
    icem,
    lambda env, **kw: mppi(env, top_k=20, **kw),  # the spread of the elites' returns, as at a preset
    lambda env, **kw: mppi(env, temperature=0.1, **kw),  # every sample weighted: the worst sets the spread
    lambda env, **kw: mppi(env, temperature_scale="reward", update_std=False, **kw),
], ids=["icem", "mppi", "mppi_all_samples", "mppi_reward_fixed_std"])
def test_planner_finds_the_known_optimum(make):
    torch.manual_seed(0)
    planner = make(ToyEnv(), num_candidates=200)
    state = TensorDict({"t": torch.tensor([[0.0], [1.0], [2.5], [4.0]])}, [4])
    action = planner(state)["action"]
    assert planner.last_plan.shape == (4, 3, 2)
    torch.testing.assert_close(action, target(state["t"]), atol=0.1, rtol=0)
    assert (cost(planner.last_plan, state) < 0.01 * random_cost(state)).all()


def test_icem_beats_cem_at_an_equal_sample_budget():
    """iCEM's point is sample efficiency: 15 iterations of a decaying population score 556
    sequences, fewer than CEM's 6 x 100, and end ~10x cheaper. (At equal iterations CEM, which
    scores more sequences and returns the refitted mean, is ahead on this quadratic toy.)"""
    env, state = ToyEnv(), states(16, t=1.0)
    assert sum(population_sizes(100, 10, 15, 0.8)) == 556
    torch.manual_seed(0)
    cem = PlanCEMPlanner(env, planning_horizon=3, optim_steps=6, num_candidates=100, top_k=10)
    cem(state)
    torch.manual_seed(0)
    planner = ICEMPlanner(env, planning_horizon=3, optim_steps=15, num_candidates=100, top_k=10)
    planner(state)
    assert cost(planner.last_plan, state).mean() < 0.3 * cost(cem.last_plan, state).mean()


def test_icem_population_decays_to_twice_top_k_and_keeps_elites():
    planner = icem(ToyEnv(), optim_steps=6, num_candidates=200, top_k=20, population_decay=0.5)
    seen = []
    score = planner.score
    planner.score = lambda state, actions: seen.append(actions.shape[1]) or score(state, actions)
    torch.manual_seed(0)
    planner(states(2))
    assert seen == [200, 100, 50, 40, 40, 40] == population_sizes(200, 20, 6, 0.5)
    assert planner.elites.shape == (2, 6, 3, 2)  # int(0.3 * 20) elites kept for the next plan


def test_icem_elites_kept_between_iterations_make_the_best_score_monotone():
    env, state = ToyEnv(), states(3, t=0.5)
    best = []
    for steps in range(1, 6):
        torch.manual_seed(0)
        planner = icem(env, optim_steps=steps, num_candidates=40, top_k=8, warm_start=False)
        best.append(planner.score(state, planner.plan(state).unsqueeze(1))[:, 0])
    best = torch.stack(best)  # the same draws, one more iteration each time
    assert (best[1:] >= best[:-1] - 1e-6).all()


# -- warm start --------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [icem, mppi], ids=["icem", "mppi"])
def test_warm_start_starts_from_the_previous_plan_shifted(make):
    torch.manual_seed(0)
    planner = make(ToyEnv())
    assert planner.warm_start  # the default for both
    seen = []
    initial = planner.initial_plan
    planner.initial_plan = lambda state: seen.append(initial(state)) or seen[-1]
    planner.plan_actions(states(2), 2)
    assert (seen[-1] == 0).all()  # the first plan starts cold
    previous = planner.last_plan
    planner(states(2, t=2.0))
    torch.testing.assert_close(seen[-1], torch.cat([previous[:, 2:], torch.zeros(2, 2, 2)], 1))
    planner.reset()
    planner(states(2))
    assert (seen[-1] == 0).all()


def test_icem_carries_the_shifted_elites_into_the_next_plan():
    torch.manual_seed(0)
    planner = icem(ToyEnv(), optim_steps=3)
    planner(states(2))
    elites = planner.elites.clone()  # (2, 3, 3, 2)
    first = []
    score = planner.score
    planner.score = lambda state, actions: first.append(actions.clone()) or score(state, actions)
    planner(states(2, t=1.0))  # one action executed
    torch.testing.assert_close(first[0][:, :3, :2], elites[:, :, 1:])  # shifted heads, fresh tails
    # a row that starts a new episode starts cold: fresh samples there
    first.clear()
    elites = planner.elites.clone()
    planner(TensorDict({"t": torch.ones(2, 1), "is_init": torch.tensor([[True], [False]])}, [2]))
    torch.testing.assert_close(first[0][1, :3, :2], elites[1, :, 1:])
    assert not torch.allclose(first[0][0, :3, :2], elites[0, :, 1:])


@pytest.mark.parametrize("make", [icem, mppi], ids=["icem", "mppi"])
def test_warm_start_lowers_the_mpc_cost_at_equal_iterations(make):
    """MPC on the toy: few iterations per plan, execute one action, replan."""
    env, mean_costs = ToyEnv(), {}
    for warm in (False, True):
        torch.manual_seed(0)
        planner = make(env, planning_horizon=4, optim_steps=2, num_candidates=32, warm_start=warm)
        state, costs = states(16), []
        for _ in range(8):
            planner(state)
            costs.append(cost(planner.last_plan, state).mean())
            state = TensorDict({"t": state["t"] + 1}, state.batch_size)
        mean_costs[warm] = torch.stack(costs[2:]).mean()
    assert mean_costs[True] < 0.8 * mean_costs[False]


# -- batching and seeds ------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [icem, mppi], ids=["icem", "mppi"])
@pytest.mark.parametrize("use_generator", [False, True], ids=["global_seed", "generator"])
def test_batched_planning_equals_separate_plannings_with_the_same_seed(make, use_generator):
    env = ToyEnv()
    times = torch.tensor([[0.0], [1.5], [3.0]])

    def run(state):
        generator = torch.Generator().manual_seed(7) if use_generator else None
        torch.manual_seed(7)
        planner = make(env, generator=generator, optim_steps=4)
        first = planner(state)["action"]
        planner(TensorDict({"t": state["t"] + 1}, state.batch_size))  # a warm-started second plan
        return first, planner.last_plan

    batched = run(TensorDict({"t": times}, [3]))
    for e in range(3):
        alone = run(TensorDict({"t": times[e]}, []))
        torch.testing.assert_close(alone[0], batched[0][e])
        torch.testing.assert_close(alone[1], batched[1][e])


def test_a_generator_makes_plans_independent_of_the_global_seed():
    plans = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)
        plans.append(icem(ToyEnv(), generator=torch.Generator().manual_seed(3)).plan(states(2)))
    torch.testing.assert_close(plans[0], plans[1])


# -- guard rails -------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1e6, -1e6], ids=["rewards_1e6", "costs_1e6"])
def test_mppi_stays_finite_with_huge_returns(scale):
    """Rewards of -1e6 * cost (or +1e6 * cost, the wrong sign) overflow a naive exp(returns / T)."""
    torch.manual_seed(0)
    state = states(3, t=1.0)
    for update_std, temperature_scale in [(False, "reward"), (True, "reward"), (True, "spread")]:
        planner = mppi(ToyEnv(scale=scale), temperature=1.0, update_std=update_std, temperature_scale=temperature_scale)
        plan = planner.plan(state)
        assert torch.isfinite(plan).all() and plan.abs().max() <= 1
    if scale > 0:  # the sign a planner maximises: the weights become the argmax, still a search
        assert (cost(plan, state) < 0.25 * random_cost(state)).all()


def test_mppi_weights_are_a_stable_softmax():
    returns = torch.tensor([[1e6, 1e6 - 2.0, 0.0], [-1e6, -1e6, -1e6], [math.nan, -math.inf, math.inf]])
    weights = mppi_weights(returns, temperature=1.0)
    torch.testing.assert_close(weights[0], torch.softmax(torch.tensor([2.0, 0.0, -1e6]), 0))
    torch.testing.assert_close(weights[1], torch.full((3,), 1 / 3))
    torch.testing.assert_close(weights[2], torch.tensor([0.0, 0.0, 1.0]))
    all_bad = mppi_weights(torch.full((2, 4), math.nan), temperature=0.1)
    torch.testing.assert_close(all_bad, torch.full((2, 4), 0.25))
    torch.testing.assert_close(mppi_weights(torch.tensor([5.0, 1.0, 3.0]), 1e-3, top_k=1), torch.tensor([1.0, 0, 0]))


def test_spread_temperature_makes_mppi_weights_scale_free():
    """``relative``: shifting or scaling the returns leaves the weights as they are, and the worst
    weighted return gets exp(-1 / temperature) of the best one's weight."""
    returns = torch.tensor([[0.3, -1.2, 0.0, -0.4], [5.0, 5.0, 5.0, 5.0]], dtype=torch.float64)
    weights = mppi_weights(returns, temperature=0.5, relative=True)
    for a, b in [(1e-6, 0.0), (1e6, -3e6), (1.0, 1e4)]:
        torch.testing.assert_close(mppi_weights(a * returns + b, temperature=0.5, relative=True), weights)
    returns, weights = returns.float(), weights.float()
    assert weights[0, 1] / weights[0, 0] == pytest.approx(math.exp(-1 / 0.5), rel=1e-5)
    torch.testing.assert_close(weights[1], torch.full((4,), 0.25))  # no spread: uniform
    top2 = mppi_weights(returns[0], temperature=1.0, top_k=2, relative=True)  # spread of the weighted two
    torch.testing.assert_close(top2, torch.tensor([math.e, 0.0, 1.0, 0.0]) / (1 + math.e))  # 0.3, 0.0
    for bad in ([math.nan, -math.inf, math.inf], [math.nan] * 3, [3e38, -3e38, 0.0]):
        assert torch.isfinite(mppi_weights(torch.tensor(bad), temperature=0.1, relative=True)).all()
    # in reward units the same returns scaled by 1e-6 give near-uniform weights
    assert mppi_weights(1e-6 * returns[0], temperature=0.5).std() < 1e-5 < weights[0].std()


def test_mppi_with_a_spread_temperature_plans_the_same_at_any_reward_scale():
    """With costs 1e-6 of the toy's, reward-unit MPPI averages its samples blindly and stalls;
    the spread temperature plans as on the unscaled toy and reaches its optimum."""
    state = TensorDict({"t": torch.tensor([[0.0], [2.5]])}, [2])
    plans = {}
    for scale_mode, scale in [("spread", 1.0), ("spread", 1e-6), ("reward", 1e-6)]:
        planner = mppi(ToyEnv(scale=scale), temperature=0.1, temperature_scale=scale_mode, update_std=True,
                       generator=torch.Generator().manual_seed(0))
        plans[scale_mode, scale] = planner.plan(state)
    torch.testing.assert_close(plans["spread", 1e-6], plans["spread", 1.0], atol=1e-4, rtol=0)
    assert (cost(plans["spread", 1e-6], state) < 0.01 * random_cost(state)).all()
    assert (cost(plans["reward", 1e-6], state) > 10 * cost(plans["spread", 1e-6], state)).all()


@pytest.mark.parametrize("make, reaches_bound", [
    (lambda env: icem(env, min_std=1e-3), True),
    (lambda env: mppi(env, update_std=False, temperature_scale="reward"), True),
    (lambda env: mppi(env, update_std=False), False),  # spread-scaled weights of a fixed std: finite, slower
    (lambda env: mppi(env, min_std=1e-3), False),
    (lambda env: mppi(env, top_k=1), False),
    (lambda env: mppi(env, temperature_scale="reward", min_std=1e-3), False),
], ids=["icem", "mppi_fixed_std_reward", "mppi_fixed_std", "mppi_update_std", "mppi_top_k_1", "mppi_update_std_reward"])
def test_an_optimum_on_the_action_bounds_gives_no_nan(make, reaches_bound):
    """The target lies outside the box: samples pile up on the bound, where they are all equal
    (zero variance); the plan must stay finite and in the box, warm started from the bound too.
    (MPPI with a refitted std, above all with top_k=1, whose weighted std is 0, collapses to
    min_std before reaching the bound: finite, but slow.)"""
    torch.manual_seed(0)
    env = ToyEnv(offset=3.0)
    planner = make(env)
    state = states(2)
    for _ in range(2):  # and again, warm started from the previous plan
        plan = planner.plan(state)
        assert torch.isfinite(plan).all() and plan.abs().max() <= 1
        if reaches_bound:
            torch.testing.assert_close(plan, torch.ones_like(plan), atol=0.1, rtol=0)
        planner.last_plan, planner.executed = plan, 1


def test_colored_noise_has_unit_variance_and_a_falling_spectrum():
    torch.manual_seed(0)
    for beta in (0.0, 1.0, 2.5):
        for horizon in (1, 2, 5, 16):
            x = colored_noise(beta, (20000, horizon))
            assert torch.isfinite(x).all()
            torch.testing.assert_close(x.var(0), torch.ones(horizon), atol=0.06, rtol=0)
    power = torch.fft.rfft(colored_noise(2.0, (20000, 16)), dim=-1).abs().pow(2).mean(0)
    assert (power[1:-1] > power[2:]).all()  # 1/f^2: the power falls with frequency
    white = torch.fft.rfft(colored_noise(0.0, (20000, 16)), dim=-1).abs().pow(2).mean(0)
    torch.testing.assert_close(white[1:-1], torch.full((7,), 16.0), rtol=0.05, atol=0)  # flat


# -- configs and the registry ------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, options, message",
    [
        ("icem", {"horizon": 0}, r"'planner\.horizon' must be > 0, got 0"),
        ("icem", {"top_k": 1}, r"'planner\.top_k' must be in \[2, planner\.num_candidates=300\], got 1"),
        ("icem", {"num_candidates": 10, "top_k": 11}, r"'planner\.top_k'"),
        ("icem", {"noise_beta": -1.0}, r"'planner\.noise_beta' must be >= 0"),
        ("icem", {"keep_elites": 1.5}, r"'planner\.keep_elites' must be in \[0, 1\]"),
        ("icem", {"population_decay": 0.0}, r"'planner\.population_decay' must be in \(0, 1\]"),
        ("icem", {"min_std": 0.0}, r"'planner\.min_std' must be > 0"),
        ("icem", {"warm_start": "yes"}, r"'planner\.warm_start' must be true or false"),
        ("icem", {"temperature": 1.0}, r"unknown option planner\.temperature for planner=icem"),
        ("mppi", {"temperature": 0.0}, r"'planner\.temperature' must be > 0, got 0"),
        ("mppi", {"noise_std": -1.0}, r"'planner\.noise_std' must be > 0"),
        ("mppi", {"optim_steps": 0}, r"'planner\.optim_steps' must be > 0"),
        ("mppi", {"top_k": 0}, r"'planner\.top_k' must be null or in \[1, planner\.num_candidates=300\], got 0"),
        ("mppi", {"top_k": 2.5}, r"'planner\.top_k' must be"),
        ("mppi", {"update_std": 1}, r"'planner\.update_std' must be true or false"),
        ("mppi", {"temperature_scale": "relative"}, r"'planner\.temperature_scale' must be one of"),
        ("mppi", {"keep_elites": 0.3}, r"unknown option planner\.keep_elites for planner=mppi"),
    ],
)
def test_bad_options_name_the_key(name, options, message):
    with pytest.raises(ConfigError, match=message):
        planner_config(name, options)


@pytest.mark.parametrize("name, cls, config", [("icem", ICEMPlanner, ICEMConfig), ("mppi", MPPIPlanner, MPPIConfig)])
def test_the_registry_builds_both_from_their_yaml(name, cls, config):
    entry = PLANNERS.get(name)
    assert entry.config is config and entry.returns_plan
    text = (CONF / f"{name}.yaml").read_text()
    options = planner_yaml(name)
    assert options.pop("name") == name
    assert planner_config(name, options) == config()  # the yaml holds the defaults
    fields = [f.name for f in dataclasses.fields(config)]
    assert list(options) == fields
    for line in text.splitlines():  # every field commented
        if line and not line.startswith("#"):
            assert line.startswith("name:") or "#" in line, line
    assert (options["horizon"], options["num_candidates"], options["optim_steps"]) == (5, 300, 30)  # as cem
    small = {"horizon": 2, "num_candidates": 8, "optim_steps": 2, **({"top_k": 2} if name == "icem" else {})}
    planner = make_planner(name, ToyEnv(), small)
    assert type(planner) is cls and isinstance(planner, SequencePlanner) and planner.warm_start
    assert (planner.planning_horizon, planner.num_candidates, planner.optim_steps) == (2, 8, 2)
    assert planner.plan_actions(states(3), 2).shape == (3, 2, 2)


def test_icem_yaml_sizes_match_cem():
    cem, options = planner_yaml("cem"), planner_yaml("icem")
    assert all(options[key] == cem[key] for key in ("horizon", "num_candidates", "top_k", "optim_steps"))


@pytest.mark.parametrize("name", ["dinowm_rl.planners.icem", "dinowm_rl.planners.mppi"])
def test_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
