"""Granular, GranularRandom and Rope (pymunk rebuilds of the paper's FleX envs), and the chamfer distance."""
import doctest
import importlib
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

pytest.importorskip("pymunk")

from dinowm_rl.data.collection import collect_episode  # noqa: E402
from dinowm_rl.envs import ENVS, make_env  # noqa: E402
from dinowm_rl.envs.chamfer import chamfer_distance  # noqa: E402
from dinowm_rl.envs.tabletop import COLOR_PUSHER  # noqa: E402
from dinowm_rl.envs.granular import (COLOR_PARTICLE, TABLE_HALF, BodyArrays, GranularEnv,  # noqa: E402
                                     RandomCountGranularEnv)
from dinowm_rl.envs.rope import RopeEnv, chain_centres  # noqa: E402
from helpers import load_recipe, tiny_config  # noqa: E402

NAMES = ["granular", "granular_random", "rope"]
PHYSICS = ["granular", "rope"]  # granular_random is granular's class: its physics needs no second run


def _env(name, **options):
    if name != "rope":
        options.setdefault("n_particles", 40)  # fewer particles: same code, faster tests
    return make_env(name, render_size=28, seed=0, **options)


def _reset_to(env, state):
    return env.reset(TensorDict({"state": torch.as_tensor(state)}, []))


def _rollout(env, state, actions):
    actions = torch.as_tensor(actions, dtype=torch.float32)
    return env.rollout(len(actions), actions=actions, auto_reset=False, tensordict=_reset_to(env, state))


# ------------------------------------------------------------------------------- chamfer
def test_chamfer_by_hand():
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert chamfer_distance(a, a) == 0.0
    assert chamfer_distance(a, a + [0.3, 0.4]) == pytest.approx(1.0)  # 0.5 each way, added
    b = np.array([[0.0, 0.0]])
    assert chamfer_distance(a, b) == pytest.approx(0.5)  # (0 + 1) / 2 one way, 0 the other
    assert chamfer_distance(b, a) == chamfer_distance(a, b)  # symmetric
    assert chamfer_distance(a[::-1], a + 0.1) == pytest.approx(chamfer_distance(a, a + 0.1))  # order-free


def test_chamfer_batches_broadcast_and_match_one_by_one():
    rng = np.random.default_rng(0)
    goals, states = rng.normal(size=(3, 1, 7, 2)), rng.normal(size=(1, 90, 5, 2))  # 270 pairs: several chunks
    batched = chamfer_distance(goals, states)
    assert batched.shape == (3, 90)
    assert batched[2, 77] == pytest.approx(chamfer_distance(goals[2, 0], states[0, 77]))
    with pytest.raises(ValueError, match="point sets"):
        chamfer_distance(np.zeros((4, 2)), np.zeros((4, 3)))


# ------------------------------------------------------------------------------ contract
@pytest.mark.parametrize("name", NAMES)
def test_registered_and_passes_torchrl_checks(name):
    env = _env(name)
    assert type(env).__name__ == ENVS.get(name).__name__ and env.metric == "chamfer"
    check_env_specs(env)
    td = env.reset()
    assert td["proprio"].shape == (2,) and torch.equal(td["proprio"], td["state"][:2])  # the pusher's position


@pytest.mark.parametrize("name", NAMES)
def test_state_round_trip(name):
    env = _env(name)
    state = env.sample_state(np.random.default_rng(5))
    assert state.dtype == np.float32 and state.shape == (env.state_dim,)
    np.testing.assert_array_equal(_reset_to(env, state)["state"].numpy(), state)
    env.set_state(state)
    np.testing.assert_array_equal(env.get_state(), state)
    np.testing.assert_array_equal(env.sample_state(np.random.default_rng(5)), state)
    with pytest.raises(ValueError, match="shape"):
        env.set_state(state[:-1])


@pytest.mark.parametrize("name", PHYSICS)
def test_same_state_and_actions_give_the_same_trajectory_whatever_came_before(name):
    env = _env(name)
    state = env.sample_state(np.random.default_rng(1))
    points = env.object_points(state)
    target = points[len(points) // 2] - state[:2]  # straight at an object point, then at random
    actions = np.random.default_rng(2).uniform(-0.25, 0.25, size=(25, 2))
    actions[:int(np.abs(target).max() / 0.2) + 3] = 0.2 * target / np.abs(target).max()
    runs = []
    for history in range(3):  # a different past before each run
        env.rollout(5 + 4 * history, env.make_explorer(history))
        runs.append(_rollout(env, state, actions)["next"])
    for run in runs[1:]:
        for key in ("state", "pixels", "proprio"):
            assert torch.equal(run[key], runs[0][key]), key
    assert env.object_moved(state, runs[0]["state"][-1].numpy())  # the pushes did touch the object


def test_granular_per_body_path_matches_pymunk_batch():
    env, plain = _env("granular"), _env("granular")
    plain._arrays = BodyArrays(plain._space, plain._arrays.bodies, use_batch=False)
    state = env.sample_state(np.random.default_rng(3))
    actions = np.random.default_rng(4).uniform(-0.25, 0.25, size=(15, 2))
    assert torch.equal(_rollout(env, state, actions)["next", "state"], _rollout(plain, state, actions)["next", "state"])


@pytest.mark.parametrize("name", PHYSICS)
@pytest.mark.parametrize("size", [17, 64])
def test_render_shape_and_motion(name, size):
    env = make_env(name, render_size=size, seed=0, **({} if name == "rope" else {"n_particles": 40}))
    rng = np.random.default_rng(0)
    start, goal = env.sample_episode(rng)
    env.set_state(start)
    frame = env.render()
    assert frame.shape == (size, size, 3) and frame.dtype == np.uint8
    assert (frame == frame[0, 0]).all(-1).mean() > 0.5  # mostly bare table
    env.set_state(goal)
    assert np.abs(env.render().astype(int) - frame.astype(int)).sum() > 0


def test_render_puts_things_where_they_are():
    env = GranularEnv(render_size=40, n_particles=1, pusher_radius=0.2, particle_radius=0.15)
    env.set_state(np.array([-1.0, -1.0, 1.0, 1.0], dtype=np.float32))  # pusher top-left, particle bottom-right
    frame = env.render().astype(int)
    blue = np.abs(frame - COLOR_PUSHER).sum(-1) < 30
    brown = np.abs(frame - COLOR_PARTICLE).sum(-1) < 30
    rows, cols = np.nonzero(blue)
    assert rows.mean() < 20 and cols.mean() < 20  # y down the rows, x along the columns
    rows, cols = np.nonzero(brown)
    assert rows.mean() > 20 and cols.mean() > 20


# ---------------------------------------------------------------------------------- scores
def test_granular_score_by_hand():
    env = GranularEnv(render_size=8, n_particles=4, success_threshold=0.15)
    goal = np.array([1.5, 1.5, 0, 0, 0.2, 0, 0, 0.2, 0.2, 0.2], dtype=np.float32)
    near = goal.copy()
    near[2::2] += 0.05  # every particle 0.05 off along x: 0.1 both ways
    near[:2] = [-1.5, -1.5]  # the pusher does not count
    verdict = env.score(goal, near)
    assert verdict["success"] is True and verdict["chamfer_dist"] == pytest.approx(0.1, abs=1e-6)
    far = goal.copy()
    far[2::2] += 0.1  # 0.2: over the threshold
    assert env.score(goal, far)["success"] is False
    batched = env.score(torch.as_tensor(np.stack([goal, goal])), np.stack([near, far]))
    assert batched["success"].tolist() == [True, False] and env.success_thresholds() == {"chamfer_dist": 0.15}


def test_rope_score_by_hand():
    env = RopeEnv(render_size=8, success_threshold=0.2)
    angles = np.zeros(env.n_links)
    centres = chain_centres(np.array([-1.25, 0.0]), angles, env.link_length)
    goal = np.concatenate([[0.0, 1.0], centres.ravel(), angles]).astype(np.float32)
    shifted = np.concatenate([[0.0, -1.0], (centres + [0.0, 0.05]).ravel(), angles]).astype(np.float32)
    verdict = env.score(goal, shifted)
    assert verdict["success"] is True and verdict["chamfer_dist"] == pytest.approx(0.1, abs=1e-6)
    turned = centres @ np.array([[0.0, 1.0], [-1.0, 0.0]])  # a quarter turn about the middle
    assert env.score(goal, np.concatenate([[0, 1], turned.ravel(), angles + math.pi / 2]))["success"] is False


# --------------------------------------------------------------------------------- episodes
def _min_gap(points):
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 9
    return gaps.min()


@pytest.mark.parametrize("n_particles", [100, 30])
def test_granular_episodes_gather_the_particles_into_a_square(n_particles):
    env = GranularEnv(render_size=8, n_particles=n_particles)
    rng = np.random.default_rng(0)
    sides = []
    for _ in range(6):
        start, goal = env.sample_episode(rng)
        for state in (start, goal):
            particles = env.object_points(state)
            assert _min_gap(particles) >= 2 * env.particle_radius  # never overlapping
            assert np.abs(particles).max() < TABLE_HALF - env.particle_radius
        particles = env.object_points(goal)
        low, high = particles.min(0) - env.particle_radius, particles.max(0) + env.particle_radius
        side = (high - low).max()
        sides.append(side)
        assert side <= math.sqrt(n_particles) * 0.23 * 0.9 + 1e-6  # the paper's pile scaled by 0.6-0.9
        outside = np.maximum(low - goal[:2], goal[:2] - high).max()  # pusher out of the square
        assert outside >= env.pusher_radius
        assert env.score(goal, start)["success"] is False
    assert np.ptp(sides) > 0.05  # random sizes
    again = GranularEnv(render_size=8, n_particles=n_particles).sample_episode(np.random.default_rng(0))
    np.testing.assert_array_equal(again[1], env.sample_episode(np.random.default_rng(0))[1])


def test_granular_random_evaluates_with_another_count():
    train, test = RandomCountGranularEnv(render_size=8, n_particles=100), RandomCountGranularEnv(render_size=8, n_particles=30)
    assert (train.state_dim, test.state_dim) == (202, 62)
    assert (train.action_dim, train.proprio_dim) == (test.action_dim, test.proprio_dim)
    start, goal = test.sample_episode(np.random.default_rng(0))
    assert test.score(goal, start)["chamfer_dist"] > 0 and test.score(goal, goal)["chamfer_dist"] == 0.0
    with pytest.raises(ValueError, match="env.n_particles"):
        GranularEnv(render_size=8, n_particles=0)


def test_rope_episodes_turn_and_shift_a_settled_rope():
    env = RopeEnv(render_size=8)
    rng = np.random.default_rng(0)
    n = env.n_links
    for _ in range(4):
        start, goal = env.sample_episode(rng)
        a, b = env.object_points(start), env.object_points(goal)
        # the same rope, moved rigidly: distances between links are kept
        np.testing.assert_allclose(np.linalg.norm(a[:, None] - a[None], axis=-1),
                                   np.linalg.norm(b[:, None] - b[None], axis=-1), atol=1e-4)
        turn = (goal[2 + 2 * n:] - start[2 + 2 * n:])
        assert np.ptp(turn) < 1e-5 and abs(turn[0]) <= math.pi / 2 + 1e-6
        assert np.abs(b.mean(0) - a.mean(0)).max() <= 1.0 + 1e-5
        assert np.abs(b).max() < TABLE_HALF
        for state in (start, goal):  # settled: a still pusher leaves it where it is
            rolled = _rollout(env, state, np.zeros((5, 2)))["next", "state"][-1].numpy()
            np.testing.assert_allclose(rolled, state, atol=1e-5)


# ----------------------------------------------------------------------------------- physics
def test_granular_pusher_pushes_and_stays_on_the_table():
    env = GranularEnv(render_size=8, n_particles=1)
    td = _rollout(env, np.array([-1.0, 0.0, 0.0, 0.0], dtype=np.float32), np.tile([0.25, 0.0], (8, 1)))
    pusher, particle = td["next", "state"][-1, :2].numpy(), td["next", "state"][-1, 2:].numpy()
    assert pusher[0] > 0.9 and abs(pusher[1]) < 1e-6  # 2 units commanded; a particle slows it a little
    assert particle[0] - pusher[0] == pytest.approx(env.pusher_radius + env.particle_radius, abs=0.02)  # pushed ahead
    td = _rollout(env, np.array([1.5, 0.0, -1.0, -1.0], dtype=np.float32), np.tile([0.25, 0.25], (10, 1)))
    assert td["next", "state"][-1, :2].numpy() == pytest.approx([TABLE_HALF - env.pusher_radius] * 2)
    # a particle jammed against a wall stops the pusher instead of leaving the table
    td = _rollout(env, np.array([1.0, 0.0, 1.5, 0.0], dtype=np.float32), np.tile([0.25, 0.0], (10, 1)))
    assert td["next", "state"][-1, 2].item() < TABLE_HALF


def test_rope_push_bends_it_without_breaking_it():
    env = RopeEnv(render_size=8)
    angles = np.zeros(env.n_links)
    centres = chain_centres(np.array([-1.25, 0.0]), angles, env.link_length)
    state = np.concatenate([[0.0, 0.4], centres.ravel(), angles]).astype(np.float32)
    final = _rollout(env, state, np.tile([0.0, -0.2], (6, 1)))["next", "state"][-1].numpy()
    moved = env.object_points(final)
    assert moved[env.n_links // 2, 1] < -0.6 and abs(moved[0, 1]) < abs(moved[env.n_links // 2, 1])  # bent
    half = env.link_length / 2
    ends = moved + half * np.stack([np.cos(final[-env.n_links:]), np.sin(final[-env.n_links:])], 1)
    starts = moved - half * np.stack([np.cos(final[-env.n_links:]), np.sin(final[-env.n_links:])], 1)
    assert np.linalg.norm(ends[:-1] - starts[1:], axis=1).max() < 0.02  # the joints hold


# --------------------------------------------------------------------------------- explorers
@pytest.mark.parametrize("name", PHYSICS)
def test_explorer_is_deterministic_and_moves_the_object(name):
    env = _env(name)
    env.set_seed(0)
    episode = collect_episode(env, env.make_explorer(7), steps=40)
    actions = episode["action"][:-1]
    assert (actions.abs() <= env.action_max).all() and actions.std(0).min() > 0.02
    env.set_seed(0)
    again = collect_episode(env, env.make_explorer(7), steps=40)
    for key in ("state", "action", "pixels"):
        assert torch.equal(again[key], episode[key]), key
    env.set_seed(0)
    assert not torch.equal(collect_episode(env, env.make_explorer(8), steps=40)["action"], episode["action"])
    moved = sum(env.object_moved(e["state"][0].numpy(), e["state"][-1].numpy())
                for e in [episode] + [collect_episode(env, env.make_explorer(k), steps=40) for k in range(3)])
    assert moved >= 3


# --------------------------------------------------------------------------------- docstrings
@pytest.mark.parametrize("module", ["dinowm_rl.envs.chamfer", "dinowm_rl.envs.granular", "dinowm_rl.envs.rope"])
def test_examples_run(module):
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# ------------------------------------------------------------------------------ end to end (tiny)
def test_end_to_end_granular_random_recipe(tmp_path):
    """The recipe on tiny sizes: trained on 12 particles, evaluated on 5 (eval_options), chamfer figures."""
    cfg = tiny_config(tmp_path, "env=granular_random", "env.n_particles=12", "env.eval_options.n_particles=5",
                      "data.n_episodes=4", "data.steps=15", "eval.budget=10")
    results = load_recipe("dinowm").run(cfg)
    assert results["metric"] == "chamfer" and results["goal_source"] == "random" and results["n_episodes"] == 2
    for key in ("chamfer_distance", "random_chamfer_distance", "do_nothing_chamfer_distance"):
        assert np.isfinite(results[key]), key
    assert all("chamfer_dist" in ep for ep in results["episodes"])
    assert results["chamfer_distance"] == pytest.approx(np.mean([ep["chamfer_dist"] for ep in results["episodes"]]))
    assert (tmp_path / "run" / "planning.gif").stat().st_size > 0
