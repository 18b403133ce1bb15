"""Gradient-descent planning through the model env (planner=gd) and the simulator-state CEM oracle."""
import doctest
import importlib
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
from dinowm_rl.envs import make_env
from dinowm_rl.errors import ConfigError
from dinowm_rl.planners import PLANNERS, PlanCEMPlanner, SequencePlanner, make_planner, planner_config
from dinowm_rl.planners.gd import GDConfig, GDPlanner
from dinowm_rl.planners.oracle import OracleConfig, SimulatorCEM, run_oracle_episode, state_cost, success_scales
from helpers import planner_yaml
from toy_planning import TargetEnv, cost, states

GD_YAML = Path(__file__).resolve().parents[1] / "recipes" / "conf" / "planner" / "gd.yaml"


def tiny_dino_env(action_dim=4, bound=3.0):
    torch.manual_seed(0)
    cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=3, action_dim=action_dim, proprio_dim=2, depth=1,
                           heads=2, dim_head=4, mlp_dim=16, dropout=0.0)
    env = DinoWMEnv(DinoWorldModel(cfg).eval(), -bound * torch.ones(action_dim), bound * torch.ones(action_dim))
    b = 2
    state = env.make_state(torch.randn(b, 2, 4, 8), torch.randn(b, 2, 2), torch.randn(b, 1, action_dim),
                           torch.randn(b, 4, 8), torch.randn(b, 2))
    return env, state


class ShiftModel(DinoWorldModel):
    """Toy dynamics with a known optimum: the latent moves by the mean of the action token."""

    def predict_next(self, visual, proprio_emb, action):
        shift = action[:, -1].view(action.shape[0], -1, 2).mean(1)
        nxt = visual[:, -1].clone()
        nxt[..., :2] += shift[:, None]
        return nxt, proprio_emb[:, -1]


# -- gd --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("optimizer, lr, bound", [("adam", 0.1, 0.05), ("sgd", 0.1, 1e-4)])
def test_gd_drives_the_cost_to_the_known_optimum(optimizer, lr, bound):
    torch.manual_seed(0)
    planner = GDPlanner(TargetEnv(), planning_horizon=3, restarts=8, optim_steps=30, lr=lr, optimizer=optimizer)
    state = states(4, t=2.0)
    plan = planner.plan(state)
    assert plan.shape == (4, 3, 2)
    assert (cost(plan, state) < bound).all()
    assert (cost(plan, state) < cost(torch.zeros_like(plan), state)).all()


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_pruned_gd_halves_its_restarts_keeps_the_best_and_still_reaches_the_optimum(monkeypatch, optimizer):
    torch.manual_seed(0)
    planner = GDPlanner(TargetEnv(), planning_horizon=3, restarts=8, optim_steps=30, lr=0.1, optimizer=optimizer,
                        prune_every=2)
    scored, best_kept = [], []
    score = planner.score

    def recording(state, actions):
        out = score(state, actions)
        scored.append(actions.shape[1])
        best_kept.append(out.detach().amax(1))
        return out

    monkeypatch.setattr(planner, "score", recording)
    state = states(4, t=2.0)
    plan = planner.plan(state)
    assert scored[:8] == [8, 8, 4, 4, 2, 2, 1, 1] and set(scored[8:]) == {1} and len(scored) == 31
    # the restarts kept are the best: the best score seen never drops when the worse half goes
    assert all((later >= earlier - 1e-6).all() for earlier, later in zip(best_kept[1:6:2], best_kept[2:7:2]))
    assert (cost(plan, state) < (0.1 if optimizer == "adam" else 1e-4)).all()  # one Adam restart: not best of 8
    assert (cost(plan, state) < 0.05 * cost(torch.zeros_like(plan), state)).all()


def test_pruning_costs_a_fraction_of_the_rollouts_and_plans_alike_on_the_toy():
    state = states(16, t=1.0)
    torch.manual_seed(0)
    full = GDPlanner(TargetEnv(), planning_horizon=3, restarts=8, optim_steps=30, lr=0.1).plan(state)
    torch.manual_seed(0)
    pruned = GDPlanner(TargetEnv(), planning_horizon=3, restarts=8, optim_steps=30, lr=0.1, prune_every=2).plan(state)
    # 8 x 2 + 4 x 2 + 2 x 2 + 1 x 25 = 53 rollouts against 8 x 31 = 248, to a comparable cost
    assert cost(pruned, state).mean() < 2 * cost(full, state).mean() + 1e-4


def test_gd_beats_cem_at_equal_model_calls_on_the_toy():
    """Equal sequence rollouts: gd 8 restarts x (30 + 1) = 248; CEM 31 candidates x 8 iterations = 248
    (gd also pays 30 backward passes). The toy is smooth, so gradients win."""
    state = states(16, t=1.0)
    torch.manual_seed(0)
    gd = GDPlanner(TargetEnv(), planning_horizon=3, restarts=8, optim_steps=30, lr=0.1).plan(state)
    torch.manual_seed(0)
    cem = PlanCEMPlanner(TargetEnv(), planning_horizon=3, optim_steps=8, num_candidates=31, top_k=4).plan(state)
    assert cost(gd, state).mean() < cost(cem, state).mean()


def test_gradients_reach_the_actions_and_not_the_model_parameters():
    env, state = tiny_dino_env()
    assert all(p.requires_grad for p in env.parameters())
    planner = GDPlanner(env, planning_horizon=2, restarts=2, optim_steps=2)
    actions = torch.zeros(2, 2, 2, 4, requires_grad=True)
    (grad,) = torch.autograd.grad(planner.score(state, actions).sum(), actions)
    assert grad.abs().sum() > 0 and torch.isfinite(grad).all()
    planner.plan(state)
    toy = TargetEnv()
    GDPlanner(toy, planning_horizon=2, restarts=2, optim_steps=3).plan(states(2))
    assert all(p.grad is None for p in [*env.parameters(), *toy.parameters()])


def test_gd_plans_the_same_under_an_outer_no_grad():
    state = states(3, t=0.5)
    torch.manual_seed(1)
    free = GDPlanner(TargetEnv(), planning_horizon=3, restarts=4, optim_steps=10).plan(state)
    torch.manual_seed(1)
    with torch.no_grad():
        planner = GDPlanner(TargetEnv(), planning_horizon=3, restarts=4, optim_steps=10)
        action = planner(state)["action"]
    torch.testing.assert_close(planner.last_plan, free)
    torch.testing.assert_close(action, free[:, 0])
    assert (cost(free, state) < 0.5 * cost(torch.zeros_like(free), state)).all()


@pytest.mark.parametrize("options", [dict(), dict(optimizer="sgd", lr=0.5, noise_std=0.3, warm_start=True)])
def test_gd_on_a_tiny_dino_env_returns_finite_in_box_plans(options):
    env, state = tiny_dino_env(bound=0.5)
    torch.manual_seed(0)
    planner = GDPlanner(env, planning_horizon=3, restarts=3, optim_steps=4, **options)
    with torch.no_grad():
        actions = planner.plan_actions(state, 2)
        planner(state)  # a second plan (warm-started from the first where enabled)
    plan = planner.last_plan
    assert actions.shape == (2, 2, 4) and plan.shape == (2, 3, 4)
    assert torch.isfinite(plan).all() and plan.abs().max() <= 0.5
    with torch.no_grad():
        assert torch.isfinite(planner.score(state, plan[:, None])).all()


def test_gd_reaches_the_goal_through_dino_wm_env_on_a_shift_model():
    cfg = WorldModelConfig(emb_dim=2, num_patches=1, history=1, action_dim=4, proprio_dim=2, depth=1, heads=1,
                           dim_head=2, mlp_dim=4)
    env = DinoWMEnv(ShiftModel(cfg), -torch.ones(4), torch.ones(4), alpha=0.0)
    goal = torch.tensor([[[1.2, -0.8]], [[-0.5, 1.5]]])  # reachable in 2 steps of at most 1 per coordinate
    state = env.make_state(torch.zeros(2, 1, 1, 2), torch.zeros(2, 1, 2), torch.zeros(2, 0, 4), goal,
                           torch.zeros(2, 2))
    torch.manual_seed(0)
    planner = GDPlanner(env, planning_horizon=2, restarts=4, optim_steps=40, lr=0.1)
    with torch.no_grad():
        plan = planner.plan(state)
        score = planner.score(state, plan[:, None])[:, 0]  # d(start, goal) - d(end, goal)
    shift = plan.view(2, 2, 2, 2).mean(2).sum(1)  # (B, 2): where the plan takes the latent
    torch.testing.assert_close(shift, goal[:, 0], atol=0.05, rtol=0)
    torch.testing.assert_close(score, state["goal_distance"][:, 0], atol=1e-3, rtol=0)  # the end is the goal


def test_warm_start_adds_the_shifted_previous_plan_as_a_restart():
    planner = GDPlanner(TargetEnv(), planning_horizon=3, restarts=2, optim_steps=2, warm_start=True)
    planner.plan_actions(states(2), 1)
    starts = planner._starts(states(2))
    assert starts.shape == (2, 3, 3, 2)
    torch.testing.assert_close(starts[:, -1], planner.initial_plan(states(2)))
    assert starts.abs().max() <= 2


@pytest.mark.parametrize("options, message", [
    ({"restarts": 0}, r"'planner\.restarts' must be > 0"),
    ({"optim_steps": 0}, r"'planner\.optim_steps' must be > 0"),
    ({"lr": 0.0}, r"'planner\.lr' must be > 0"),
    ({"lr": "big"}, r"'planner\.lr' must be a number"),
    ({"optimizer": "lbfgs"}, r"'planner\.optimizer' must be one of adam, sgd, got 'lbfgs'"),
    ({"noise_std": -0.1}, r"'planner\.noise_std' must be >= 0"),
    ({"horizon": 2.5}, r"'planner\.horizon' must be an integer"),
    ({"warm_start": "no"}, r"'planner\.warm_start' must be true or false"),
    ({"prune_every": -1}, r"'planner\.prune_every' must be >= 0"),
    ({"top_k": 3}, r"unknown option planner\.top_k for planner=gd; known: planner\.horizon, planner\.restarts"),
])
def test_bad_gd_options_name_the_key(options, message):
    with pytest.raises(ConfigError, match=message):
        planner_config("gd", options)


def test_registry_builds_gd_and_the_recipe_yaml_lists_every_default():
    entry = PLANNERS.get("gd")
    assert entry.config is GDConfig and entry.returns_plan
    planner = make_planner("gd", TargetEnv(), {"horizon": 2, "restarts": 3, "optimizer": "sgd", "warm_start": True})
    assert isinstance(planner, GDPlanner) and isinstance(planner, SequencePlanner)
    assert (planner.planning_horizon, planner.restarts, planner.optimizer, planner.warm_start) == (2, 3, "sgd", True)
    assert GDConfig() == GDConfig(horizon=5, restarts=8, optim_steps=30, lr=0.1, optimizer="adam", noise_std=0.0,
                                  warm_start=False, prune_every=0)
    node = planner_yaml("gd")
    assert node.pop("name") == "gd"
    assert planner_config("gd", node) == GDConfig()
    assert set(node) == set(GDConfig.__dataclass_fields__)
    lines = [line for line in GD_YAML.read_text().splitlines() if line and not line.startswith("#")]
    assert all("#" in line for line in lines if not line.startswith("name:"))  # every field is commented


# -- oracle ----------------------------------------------------------------------------------------
def pusht():
    return make_env("pusht", render_size=16)


def replay(env, start, actions):
    """The state reached from ``start`` by raw ``actions`` (steps, a)."""
    env.set_state(start)
    for a in np.asarray(actions, dtype=np.float64).reshape(-1, env.action_dim):
        env._apply_action(np.clip(a, -env.action_max, env.action_max))
    return env.get_state().astype(np.float64)


def easy_pusht_episodes(frameskip=5):
    """(start, goal, tokens) with goals reached by 1-2 known tokens: pushes that move and turn the
    block, a free move, and two explorer snippets from random starts."""
    env = pusht()
    fixed = [
        ([256, 238, 256, 256, 0, 0, 0], np.tile([0, 40.0], (2 * frameskip, 1))),  # push the bar down
        ([180, 300, 256, 256, 0.3, 0, 0], np.tile([30, -20.0], (frameskip, 1))),  # nudge and turn it
        ([100, 100, 300, 300, 1.0, 0, 0], np.tile([50, 10.0], (2 * frameskip, 1))),  # the pusher alone
    ]
    episodes = [(np.array(s, dtype=np.float64), replay(env, np.array(s, dtype=np.float64), a), len(a) // frameskip)
                for s, a in fixed]
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        start = env.sample_state(rng).astype(np.float64)
        explorer = env.make_explorer(seed).act  # the data-collection policy, on the true state
        env.set_state(start)
        actions = []
        for _ in range(2 * frameskip):
            actions.append(explorer(env.get_state()))
            env._apply_action(np.clip(actions[-1], -env.action_max, env.action_max))
        episodes.append((start, replay(env, start, actions), 2))
    return episodes


def test_oracle_reaches_easy_pusht_goals():
    cfg = OracleConfig(horizon=3, num_candidates=64, top_k=8, optim_steps=4, seed=0)
    env = pusht()
    for start, goal, tokens in easy_pusht_episodes():
        final, costs = run_oracle_episode(pusht, start, goal, budget_tokens=tokens + 1, frameskip=5, cfg=cfg,
                                          return_costs=True)
        verdict = env.score(goal, final)
        assert verdict["success"], (start, goal, verdict)
        assert np.isfinite(costs).all()


def test_oracle_reaches_point_goals():
    cfg = OracleConfig(horizon=4, num_candidates=48, top_k=6, optim_steps=4, seed=0)
    env = make_env("point", render_size=8)
    rng = np.random.default_rng(0)
    for _ in range(4):
        start = env.sample_state(rng)
        goal = np.clip(start + rng.uniform(-0.8, 0.8, 2), -1, 1)  # at most 0.8 per axis: 8 steps of 0.1
        final = run_oracle_episode(lambda: make_env("point", render_size=8), start, goal, budget_tokens=4,
                                   frameskip=3, cfg=cfg)
        assert env.score(goal, final)["success"]


def test_oracle_plans_stay_in_the_box_never_lose_to_their_init_and_cost_no_nan():
    env = pusht()
    oracle = SimulatorCEM(pusht, OracleConfig(num_candidates=16, top_k=4, optim_steps=2, seed=0, pool=2))
    start = np.array([256, 238, 256, 256, 0, 0, 0.0])
    init = np.tile([0, 40.0], (2, 5, 1))
    goal = replay(env, start, init)
    plan = oracle.plan_raw(start, goal, horizon_tokens=2, frameskip=5, init=init)
    assert plan.shape == (2, 5, 2) and np.abs(plan).max() <= env.action_max
    assert oracle.last_cost <= state_cost(env, goal, replay(env, start, init), success_scales(env)) + 1e-9
    assert oracle.rollouts == 1 + 2 * 16
    oracle.close()
    # the cost: distances over the success thresholds; a NaN state costs inf, never NaN
    assert success_scales(env) == {"pos_dist": 20.0, "angle_dist": math.pi / 9}
    costs = state_cost(env, goal, np.stack([goal, goal + 1, np.full(7, np.nan)]), {"pos_dist": 20.0})
    assert costs[0] == 0 and np.isfinite(costs[1]) and costs[2] == np.inf
    with pytest.raises(ConfigError, match=r"'oracle\.top_k' must be in \[2, oracle\.num_candidates=4\]"):
        OracleConfig(num_candidates=4, top_k=5)


@pytest.mark.parametrize("name", ["dinowm_rl.planners.gd", "dinowm_rl.planners.oracle"])
def test_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_oracle_processes_split_candidates_without_changing_the_plan():
    env = pusht()
    start = np.array([256, 238, 256, 256, 0, 0, 0.0])
    goal = replay(env, start, np.tile([0, 40.0], (2, 5, 1)))
    plans = []
    for pool in (1, 2):
        oracle = SimulatorCEM(pusht, OracleConfig(num_candidates=16, top_k=4, optim_steps=2, seed=3, pool=pool))
        plans.append((oracle.plan_raw(start, goal, horizon_tokens=2, frameskip=5), oracle.last_cost))
        assert (oracle.pool._executor is not None) == (pool == 2)  # two worker processes did roll out
        oracle.close()
    np.testing.assert_array_equal(plans[0][0], plans[1][0])
    assert plans[0][1] == plans[1][1]


def test_a_rollout_pool_kept_across_episodes_stays_open_and_a_lambda_cannot_go_to_workers():
    from dinowm_rl.envs.rollouts import RolloutPool

    cfg = OracleConfig(horizon=2, num_candidates=8, top_k=2, optim_steps=1, seed=0)
    with RolloutPool(pusht) as pool:
        start = np.array([256, 238, 256, 256, 0, 0, 0.0])
        for _ in range(2):  # the oracle of each episode uses the shared copies and leaves them open
            final = run_oracle_episode(pusht, start, start, budget_tokens=1, frameskip=5, cfg=cfg, rollout_pool=pool)
            assert final.shape == (7,)
        assert pool.states(start, np.zeros((1, 1, 5, 2))).shape == (1, 1, 7)
    with pytest.raises(ValueError, match="picklable make_env"):
        RolloutPool(lambda: pusht(), workers=2)


def test_rollout_workers_that_cannot_build_the_env_fall_back_to_this_process(caplog, monkeypatch):
    """An env registered at run time is unknown to the worker processes: the pool warns and rolls out here."""
    from functools import partial

    from dinowm_rl.envs import ENVS
    from dinowm_rl.envs.point import PointEnv
    from dinowm_rl.envs.rollouts import RolloutPool

    monkeypatch.setitem(ENVS._entries, "point_registered_in_this_process_only", PointEnv)  # removed afterwards
    factory = partial(make_env, "point_registered_in_this_process_only", render_size=8)
    starts, tokens = np.zeros((4, 2)), np.full((4, 2, 3, 2), 0.05)
    with RolloutPool(factory, workers=1) as here, RolloutPool(factory, workers=2) as pool:
        expected = here.states(starts, tokens)
        with caplog.at_level("WARNING", logger="dinowm_rl.envs.rollouts"):
            np.testing.assert_array_equal(pool.states(starts, tokens), expected)
        assert "rolling out in this process" in caplog.text and pool.workers == 1
        np.testing.assert_array_equal(pool.states(starts, tokens), expected)  # later batches stay here


@pytest.mark.parametrize("worker", ["rollout", "dataset"])
def test_worker_processes_free_their_pymunk_space_at_exit_before_module_teardown(worker, monkeypatch):
    """A pymunk space sits in a reference cycle with its bodies, so dropping the env does not free it;
    left to the interpreter's last collection (after module globals are cleared), its finalizer printed
    "Exception ignored from callback for ffi.gc ... 'new_handle'" at the end of runs. Each worker
    initializer registers an exit hook that drops its env and collects: no space is left after it."""
    import atexit
    import gc
    from functools import partial

    import pymunk

    from dinowm_rl.data import dataset
    from dinowm_rl.envs import rollouts

    make_env("pusht", render_size=16)  # first imports first: they may register exit hooks of their own
    hooks = []
    monkeypatch.setattr(atexit, "register", hooks.append)  # capture, so this process's exit is untouched
    gc.collect()
    # type(), not isinstance(): isinstance reads __class__, which warns on torch's deprecated reduce_op
    spaces = lambda: sum(type(o) is pymunk.Space for o in gc.get_objects())  # noqa: E731
    before = spaces()
    if worker == "rollout":
        monkeypatch.setattr(rollouts, "_WORKER_ENV", None)
        rollouts._start_worker(partial(make_env, "pusht", render_size=16))
        rollouts._worker_roll_out(np.array([[256, 238, 256, 256, 0, 0, 0.0]]), np.zeros((1, 1, 5, 2)))
    else:
        monkeypatch.setattr(dataset, "_WORKER_COLLECTOR", None)
        dataset._init_worker(dataset.DatasetSpec(env="pusht", n_episodes=1, steps=2, seed=0, render_size=16))
        dataset._collect_in_worker(0)
    assert spaces() > before  # the worker's env holds one
    assert len(hooks) == 1, "the worker initializer registers one exit hook"
    gc.disable()  # only the hook's own collection may free the space
    try:
        hooks[0]()
        assert spaces() == before
    finally:
        gc.enable()

