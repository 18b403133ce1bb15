"""The GoalEnv contract on every registry env, the point env, episode collection and the lazy registry."""
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from dinowm_rl.data.collection import collect_episode
from dinowm_rl.envs import ENVS, GoalEnv, make_env
from dinowm_rl.errors import MissingDependencyError

ENV_NAMES = ["point", "pusht"]


@pytest.fixture(params=ENV_NAMES)
def env(request) -> GoalEnv:
    if request.param == "pusht":
        pytest.importorskip("pymunk")
    return make_env(request.param, render_size=28, seed=0)


def _reset_to(env, state):
    return env.reset(TensorDict({"state": torch.as_tensor(state)}, []))


# ------------------------------------------------------------------ contract
def test_is_goal_env_and_passes_torchrl_checks(env):
    assert isinstance(env, GoalEnv)
    check_env_specs(env)


def test_dims_and_keys_match_specs(env):
    td = env.reset()
    assert td["pixels"].shape == (28, 28, 3) and td["pixels"].dtype == torch.uint8
    assert td["proprio"].shape == (env.proprio_dim,) and td["proprio"].dtype == torch.float32
    assert td["state"].shape == (env.state_dim,) and td["state"].dtype == torch.float32
    assert env.action_spec.shape == (env.action_dim,) and env.action_spec.dtype == torch.float32
    space = env.action_spec.space
    assert torch.equal(space.high, torch.full((env.action_dim,), env.action_max))
    assert torch.equal(space.low, -space.high)


def test_reset_from_state_round_trips(env):
    state = env.sample_state(np.random.default_rng(5))
    td = _reset_to(env, state)
    np.testing.assert_array_equal(td["state"].numpy(), state)
    np.testing.assert_array_equal(env.get_state(), state)
    # TorchRL's own spelling of a deterministic reset
    td = env.reset(TensorDict({"state": torch.as_tensor(state)}, []), set_state=True)
    np.testing.assert_array_equal(td["state"].numpy(), state)
    with pytest.raises(ValueError, match="state"):
        env.reset(set_state=True)


def test_same_start_and_actions_give_same_trajectory(env):
    state = env.sample_state(np.random.default_rng(1))
    actions = torch.as_tensor(np.random.default_rng(2).uniform(-1, 1, size=(8, env.action_dim)) * env.action_max,
                              dtype=torch.float32)
    runs = []
    for _ in range(2):
        env.rand_step(env.reset())  # a different history before each run
        runs.append(env.rollout(8, actions=actions, auto_reset=False, tensordict=_reset_to(env, state)))
    for key in ("pixels", "state", "proprio"):
        assert torch.equal(runs[0]["next", key], runs[1]["next", key])


def test_score(env):
    state = env.sample_state(np.random.default_rng(3))
    verdict = env.score(state, state)
    assert verdict["success"] is True
    distances = {k: v for k, v in verdict.items() if k != "success"}
    assert distances and all(k.endswith("_dist") for k in distances)
    assert all(isinstance(v, float) and v == 0.0 for v in distances.values())
    # tensors are accepted and batches give arrays
    far = env.sample_state(np.random.default_rng(4))
    batched = env.score(torch.as_tensor(np.stack([state, state])), np.stack([state, far]))
    assert batched["success"].shape == (2,) and batched["success"][0]


def test_sample_state_is_valid_and_reproducible(env):
    a = env.sample_state(np.random.default_rng(7))
    assert a.shape == (env.state_dim,) and a.dtype == np.float32
    np.testing.assert_array_equal(a, env.sample_state(np.random.default_rng(7)))
    assert not np.array_equal(a, env.sample_state(np.random.default_rng(8)))
    env.set_state(a)
    np.testing.assert_array_equal(env.get_state(), a)


def test_seeded_random_starts(env):
    env.set_seed(11)
    first = env.reset()["state"]
    env.set_seed(11)
    assert torch.equal(env.reset()["state"], first)


def test_explorer_is_a_tensordict_policy_for_rollout(env):
    policy = env.make_explorer(seed=3)
    assert "state" in policy.in_keys and policy.out_keys == ["action"]
    env.set_seed(0)
    rollout = env.rollout(30, policy)
    actions = rollout["action"]
    assert actions.shape == (30, env.action_dim) and actions.dtype == torch.float32
    assert (actions.abs() <= env.action_max).all() and actions.std(0).min() > 0
    # same seeds, same trajectory
    env.set_seed(0)
    assert torch.equal(env.rollout(30, env.make_explorer(seed=3))["action"], actions)


def test_object_moved_is_bool(env):
    state = env.sample_state(np.random.default_rng(0))
    assert env.object_moved(state, state) is False


# ----------------------------------------------------------------- point env
def test_point_dynamics_clip_action_and_box():
    env = make_env("point", render_size=16, action_max=0.1)
    td = _reset_to(env, np.array([0.95, 0.0], dtype=np.float32))
    td = env.step(td.set("action", torch.tensor([0.5, -0.03])))["next"]
    torch.testing.assert_close(td["state"], torch.tensor([1.0, -0.03]))  # x: clipped to 0.1, then to the box
    torch.testing.assert_close(td["proprio"], td["state"])


@pytest.mark.parametrize("threshold, success", [(0.1, True), (0.04, False)])
def test_point_success_threshold_option(threshold, success):
    env = make_env("point", render_size=8, success_threshold=threshold)
    verdict = env.score(np.array([0.0, 0.0]), np.array([0.03, 0.04]))  # distance 0.05
    assert verdict["success"] is success
    assert verdict["pos_dist"] == pytest.approx(0.05)


@pytest.mark.parametrize("render_size", [1, 7, 28, 64])
def test_point_renders_a_moving_dot_at_any_size(render_size):
    env = make_env("point", render_size=render_size)
    check_env_specs(env)
    env.set_state(np.array([-0.5, -0.5]))
    frame = env.render()
    assert frame.shape == (render_size, render_size, 3) and frame.dtype == np.uint8
    dot = (frame != 255).any(-1)
    assert dot.any()
    if render_size > 1:
        rows, cols = np.nonzero(dot)
        assert rows.mean() < render_size / 2 and cols.mean() < render_size / 2  # top-left quadrant
        env.set_state(np.array([0.5, 0.5]))
        assert not np.array_equal(env.render(), frame)


def test_point_explorer_wanders_the_box():
    env = make_env("point", render_size=8, seed=0)
    positions = collect_episode(env, env.make_explorer(seed=0), steps=300)["state"].numpy()
    steps = np.diff(positions, axis=0)
    assert np.ptp(positions, axis=0).min() > 0.8  # travels, not jitters in place
    # momentum: consecutive displacements are correlated
    assert np.mean(np.sum(steps[1:] * steps[:-1], axis=1)) > 0


# ---------------------------------------------------------------- collection
def _reference_collect_episode(env, explorer, steps: int) -> TensorDict:
    """The hand-written loop that generated datasets before ``collect_episode`` used ``env.rollout``."""
    td = env.reset()
    frames, proprios, states, actions = [td["pixels"]], [td["proprio"]], [td["state"]], []
    for _ in range(steps):
        action = torch.as_tensor(explorer(env.get_state()), dtype=torch.float32)
        td = env.step(td.set("action", action))["next"]
        actions.append(action)
        frames.append(td["pixels"])
        proprios.append(td["proprio"])
        states.append(td["state"])
    actions.append(torch.zeros_like(actions[0]))  # padding row for the final frame
    n = steps + 1
    return TensorDict(
        {
            "step": torch.arange(n),
            "pixels": torch.stack(frames),
            "action": torch.stack(actions),
            "proprio": torch.stack(proprios),
            "state": torch.stack(states),
        },
        batch_size=[n],
    )


@pytest.mark.parametrize("seed", [0, 1, 2024])
def test_collect_episode_matches_the_hand_written_loop_bit_for_bit(seed):
    pytest.importorskip("pymunk")
    from dinowm_rl.envs.pusht import PushTEnv, PushTExplorer

    env = PushTEnv(render_size=28)
    env.set_seed(seed)
    expected = _reference_collect_episode(env, PushTExplorer(np.random.default_rng(seed), env.action_max), 40)
    env.set_seed(seed)
    got = collect_episode(env, env.make_explorer(seed), 40)
    assert set(got.keys()) == set(expected.keys())
    for key in expected.keys():
        assert got[key].dtype == expected[key].dtype and torch.equal(got[key], expected[key]), key


def test_collect_episode_layout_and_start():
    env = make_env("point", render_size=8, seed=0)
    start = np.array([0.2, -0.3], dtype=np.float32)
    start_td = TensorDict({"state": torch.as_tensor(start)}, [])
    episode = collect_episode(env, env.make_explorer(seed=1), steps=6, start=start_td)
    assert episode.batch_size == (7,) and episode["step"].tolist() == list(range(7))
    np.testing.assert_array_equal(episode["state"][0].numpy(), start)
    # row t + 1 is row t moved by row t's action; the last action is padding
    torch.testing.assert_close(episode["state"][1:], (episode["state"][:-1] + episode["action"][:-1]).clamp(-1, 1))
    assert torch.equal(episode["action"][-1], torch.zeros(2))
    with pytest.raises(ValueError, match="steps"):
        collect_episode(env, env.make_explorer(seed=1), steps=0)


# ------------------------------------------------------------------ registry
def test_registry_lists_envs_without_importing_them():
    code = (
        "import sys\n"
        "from dinowm_rl.envs import ENVS\n"
        "assert {'pusht', 'point'} <= set(ENVS.names()), ENVS.names()\n"
        "loaded = [m for m in ('dinowm_rl.envs.pusht', 'dinowm_rl.envs.point', 'pymunk') if m in sys.modules]\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_make_env_builds_registered_classes():
    assert type(make_env("point", render_size=8)) is ENVS.get("point")
    assert make_env("point", render_size=8, success_threshold=0.3).success_threshold == 0.3


def test_missing_optional_package_names_the_pip_command(monkeypatch):
    monkeypatch.setattr(ENVS, "_entries", dict(ENVS._entries))  # the fake entry leaves with the test
    ENVS.add_lazy("fake-sim", "fake_sim_env:FakeEnv", requires=("fake_sim_not_installed",), pip="pip install fake-sim")
    assert "fake-sim" in ENVS.names()
    with pytest.raises(MissingDependencyError, match="pip install fake-sim"):
        make_env("fake-sim", render_size=8)
