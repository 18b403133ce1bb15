"""PushT environment: success test, state round-trips, determinism, specs, rendering, explorer.

The GoalEnv contract shared with the other envs is tested in test_envs.py; this file is PushT's physics.
"""
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from dinowm_rl.envs import ENVS, make_env
from dinowm_rl.envs.pusht import PushTEnv


def _state(agent=(100.0, 100.0), block=(300.0, 300.0), angle=0.3, vel=(0.0, 0.0)):
    return np.array([*agent, *block, angle, *vel], dtype=np.float32)


def _step(env, td, action):
    return env.step(td.set("action", torch.as_tensor(action, dtype=torch.float32)))["next"]


@pytest.fixture(scope="module")
def score():
    return PushTEnv(render_size=16, seed=0).score


def test_registered():
    assert ENVS.get("pusht") is PushTEnv
    env = make_env("pusht", render_size=32)
    assert env.render_size == 32
    assert (env.action_dim, env.proprio_dim, env.state_dim) == (2, 4, 7)


@pytest.mark.parametrize("bad", [0, -3, 2.5, "64", True])
def test_render_size_validated(bad):
    with pytest.raises(ValueError, match="env.render_size"):
        PushTEnv(render_size=bad)


def test_success_inside_thresholds(score):
    goal = _state()
    now = goal.copy()
    now[:4] += np.array([5.0, -5.0, 5.0, 5.0])  # |d| = 10
    now[4] += math.pi / 9 - 0.01
    out = score(goal, now)
    assert out["success"] is True
    assert out["pos_dist"] == pytest.approx(10.0, abs=1e-4)


def test_success_fails_just_over_position_threshold(score):
    goal = _state()
    now = goal.copy()
    now[2] += 20.05
    out = score(goal, now)
    assert not out["success"] and out["pos_dist"] > 20
    # the agent's position counts too, not only the block's
    now = goal.copy()
    now[0] += 12.0
    now[3] += 16.2  # sqrt(12^2 + 16.2^2) ~ 20.16
    assert not score(goal, now)["success"]


def test_success_fails_just_over_angle_threshold(score):
    goal = _state(angle=1.0)
    now = goal.copy()
    now[4] = 1.0 + math.pi / 9 + 0.01
    out = score(goal, now)
    assert not out["success"]
    assert out["angle_dist"] == pytest.approx(math.pi / 9 + 0.01, abs=1e-5)


def test_success_wraps_angles(score):
    out = score(_state(angle=0.05), _state(angle=2 * math.pi - 0.05))
    assert out["success"]
    assert out["angle_dist"] == pytest.approx(0.1, abs=1e-5)
    assert score(_state(angle=0.0), _state(angle=math.pi))["angle_dist"] == pytest.approx(math.pi)


def test_success_batched(score):
    goal = np.stack([_state(), _state()])
    now = goal.copy()
    now[1, 2] += 25.0
    out = score(goal, now)
    assert out["success"].tolist() == [True, False]
    assert out["pos_dist"].shape == (2,)


def test_set_get_round_trip():
    env = PushTEnv(render_size=32, seed=0)
    for s in (_state(), _state((50.5, 420.25), (123.4, 333.3), -2.9, (3.5, -7.25)), _state(angle=4.0)):
        env.set_state(s)
        np.testing.assert_allclose(env.get_state(), s, atol=1e-6)


def test_deterministic_from_set_state():
    s = _state(agent=(200.0, 380.0), block=(256.0, 256.0), angle=0.0, vel=(5.0, -3.0))
    actions = np.random.default_rng(0).uniform(-60, 60, size=(30, 2))
    actions[:10] = [0.0, -60.0]  # drive the pusher into the block
    finals = []
    for seed in (1, 2):
        env = PushTEnv(render_size=32, seed=seed)
        env.rand_step(env.reset())  # different histories before the set
        env.set_state(s)
        td = env.reset(TensorDict({"state": torch.as_tensor(s)}, []))
        for a in actions:
            td = _step(env, td, a)
        finals.append(env.get_state())
    np.testing.assert_array_equal(finals[0], finals[1])
    assert np.linalg.norm(finals[0][2:4] - s[2:4]) > 1.0 or abs(finals[0][4] - s[4]) > 0.01


def test_reset_to_given_state():
    env = PushTEnv(render_size=32, seed=0)
    s = _state((111.0, 222.0), (333.0, 244.0), 1.25, (0.5, -0.5))
    td = env.reset(TensorDict({"state": torch.as_tensor(s)}, []))
    np.testing.assert_allclose(td["state"].numpy(), s, atol=1e-6)
    np.testing.assert_allclose(td["proprio"].numpy(), s[[0, 1, 5, 6]], atol=1e-6)


def test_seeding_reproduces_initial_state():
    a, b, c = (PushTEnv(render_size=16, seed=k) for k in (7, 7, 8))
    sa, sb, sc = a.reset()["state"], b.reset()["state"], c.reset()["state"]
    torch.testing.assert_close(sa, sb)
    assert not torch.equal(sa, sc)
    a.set_seed(3)
    b.set_seed(3)
    torch.testing.assert_close(a.reset()["state"], b.reset()["state"])


def test_random_initial_state_ranges():
    env = PushTEnv(render_size=16, seed=0)
    states = np.stack([env.reset()["state"].numpy() for _ in range(50)])
    assert states[:, :2].min() >= 50 and states[:, :2].max() <= 450
    assert states[:, 2:4].min() >= 100 and states[:, 2:4].max() <= 400
    assert states[:, 4].min() >= -math.pi and states[:, 4].max() < math.pi
    assert np.all(states[:, 5:] == 0)


def test_check_env_specs():
    check_env_specs(PushTEnv(render_size=64, seed=0))


def test_render_shape_and_block_motion_visible():
    env = PushTEnv(render_size=64, seed=0)
    td = env.reset(TensorDict({"state": torch.as_tensor(_state())}, []))
    assert td["pixels"].shape == (64, 64, 3) and td["pixels"].dtype == torch.uint8
    img0 = env.render()
    assert img0.shape == (64, 64, 3) and img0.dtype == np.uint8
    env.set_state(_state(block=(330.0, 300.0)))
    img1 = env.render()
    assert np.abs(img1.astype(int) - img0.astype(int)).sum() > 1000
    # white background, with the blue pusher somewhere
    assert (img0 == 255).all(-1).mean() > 0.5
    assert ((img0[..., 2] > 180) & (img0[..., 0] < 120)).any()


@pytest.mark.parametrize("direction", [(1, 0), (-1, 0), (0, 1), (0, -1), (0.6, -0.8)])
def test_relative_action_moves_agent(direction):
    env = PushTEnv(render_size=16, seed=0)
    s = _state(agent=(256.0, 256.0), block=(420.0, 100.0), angle=0.0)
    td = env.reset(TensorDict({"state": torch.as_tensor(s)}, []))
    d = np.array(direction, dtype=np.float32)
    for _ in range(3):
        td = _step(env, td, 40.0 * d)
    moved = td["state"].numpy()[:2] - s[:2]
    assert moved @ d > 20.0
    assert abs(moved @ np.array([-d[1], d[0]])) < 1.0


def test_action_is_clipped():
    env = PushTEnv(render_size=16, seed=0, action_max=10.0)
    s = _state(agent=(256.0, 256.0), block=(420.0, 100.0), angle=0.0)
    td = env.reset(TensorDict({"state": torch.as_tensor(s)}, []))
    big = _step(env, td, [1000.0, 0.0])["state"].numpy()
    td = env.reset(TensorDict({"state": torch.as_tensor(s)}, []))
    capped = _step(env, td, [10.0, 0.0])["state"].numpy()
    np.testing.assert_allclose(big, capped, atol=1e-5)


def test_explorer_moves_block():
    env = PushTEnv(render_size=16, seed=0)
    moved = 0
    for k in range(20):
        env.set_seed(k)
        rollout = env.rollout(50, env.make_explorer(100 + k))
        actions = rollout["action"].numpy()
        assert actions.shape == (50, 2) and np.all(np.abs(actions) <= env.action_max)
        s0, s = rollout["state"][0].numpy(), rollout["next", "state"][-1].numpy()
        moved += bool(np.linalg.norm(s[2:4] - s0[2:4]) > 10.0 or abs(s[4] - s0[4]) > 0.2)
        # varied actions, not a constant push
        assert np.std(actions, axis=0).min() > 2.0
    assert moved >= 14, f"explorer moved the block in only {moved}/20 trajectories"


def test_explorer_noise_sets_the_jitter_of_the_data_actions():
    def jitter(env, seed):
        env.set_seed(seed)
        actions = env.rollout(40, env.make_explorer(seed))["action"].numpy()
        return np.abs(np.diff(actions, axis=0)).mean()  # step-to-step change of the action

    default, explicit = PushTEnv(render_size=16, seed=0), PushTEnv(render_size=16, seed=0, explorer_noise=0.1)
    np.testing.assert_array_equal(default.rollout(20, default.make_explorer(3))["action"].numpy(),
                                  explicit.rollout(20, explicit.make_explorer(3))["action"].numpy())
    calm, jerky = PushTEnv(render_size=16, seed=0, explorer_noise=0.0), PushTEnv(render_size=16, seed=0,
                                                                               explorer_noise=0.4)
    seeds = range(5)
    assert sum(jitter(jerky, s) for s in seeds) > 2 * sum(jitter(calm, s) for s in seeds)
    with pytest.raises(ValueError, match="env.explorer_noise must be >= 0"):
        PushTEnv(render_size=16, explorer_noise=-0.1)
