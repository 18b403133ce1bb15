"""The MuJoCo envs: PointMaze (gymnasium-robotics U-maze) and Reacher (DM Control), rendered headless.

Contract checks shared by both, then each env's physics, task and frames, then one tiny run of the
recipe on PointMaze (the "end to end" section at the bottom).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco (torchrl does)

import doctest  # noqa: E402
import importlib  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

pytest.importorskip("mujoco")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from dinowm_rl.data.collection import collect_episode  # noqa: E402
from dinowm_rl.envs import ENVS, make_env  # noqa: E402

MODULES = {"pointmaze": "gymnasium_robotics", "reacher": "dm_control"}


def _needs(name):
    pytest.importorskip(MODULES[name])


@pytest.fixture(scope="module")
def maze():
    _needs("pointmaze")
    env = make_env("pointmaze", render_size=28, seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def reacher():
    _needs("reacher")
    env = make_env("reacher", render_size=28, seed=0)
    yield env
    env.close()


@pytest.fixture(params=["maze", "reacher"])
def env(request):
    """Each env in turn (every renderer costs a GL context, about a second of CPU: envs are shared)."""
    return request.getfixturevalue(request.param)


def _reset_to(env, state):
    return env.reset(TensorDict({"state": torch.as_tensor(state)}, []))


def _rollout(env, state, actions):
    """States (T, s) and frames (T, S, S, 3) after each of ``actions`` (T, a) from ``state``."""
    td = _reset_to(env, state)
    states, frames = [], []
    for a in actions:
        td = env.step(td.set("action", torch.as_tensor(a, dtype=torch.float32)))["next"]
        states.append(td["state"].numpy())
        frames.append(td["pixels"].numpy())
    return np.stack(states), np.stack(frames)


# ------------------------------------------------------------------ contract
def test_registered_and_passes_torchrl_checks(env):
    assert type(env) is ENVS.get(env.__class__.__name__.replace("Env", "").lower())
    check_env_specs(env)
    assert (env.action_dim, env.state_dim) == (2, 4) and env.action_max == 1.0


def test_state_round_trip_is_exact(env):
    state = env.sample_state(np.random.default_rng(5))
    assert state.shape == (4,) and state.dtype == np.float32
    td = _reset_to(env, state)
    np.testing.assert_array_equal(td["state"].numpy(), state)
    np.testing.assert_array_equal(env.get_state(), state)
    env.rollout(7, env.make_explorer(seed=1), auto_reset=False, tensordict=td)
    observed = env.get_state()
    env.set_state(observed)
    np.testing.assert_array_equal(env.get_state(), observed)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.set_state(np.zeros(3))


def test_reset_to_an_observed_state_replays_frames_and_future_exactly(env):
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, size=(12, 2))
    start = env.sample_state(np.random.default_rng(3))
    states, frames = _rollout(env, start, actions)
    env.rand_step(env.reset())  # another history in between
    # restart from the observed state after step 5, replay the remaining actions
    again_states, again_frames = _rollout(env, states[5], actions[6:])
    np.testing.assert_array_equal(again_states, states[6:])
    np.testing.assert_array_equal(again_frames, frames[6:])
    assert np.abs(np.diff(frames.astype(int), axis=0)).sum() > 0  # the frames do show the motion


def test_render_at_two_sizes_and_after_close(env):
    name = type(env).__name__.replace("Env", "").lower()
    state = env.sample_state(np.random.default_rng(0))
    env.set_state(state)
    small = env.render()
    large_env = make_env(name, render_size=64, seed=0)
    large_env.set_state(state)
    large = large_env.render()
    for size, frame in ((28, small), (64, large)):
        assert frame.shape == (size, size, 3) and frame.dtype == np.uint8
        assert frame.std() > 5  # not a blank picture
    large_env.close()  # frees the GL context; rendering again makes a new one
    assert large_env._renderer is None
    np.testing.assert_array_equal(large_env.render(), large)
    large_env.close()


def test_score_accepts_tensors_and_batches(env):
    state = env.sample_state(np.random.default_rng(3))
    verdict = env.score(state, state)
    assert verdict["success"] is True and set(verdict) == {"success", *env.success_thresholds()}
    assert all(v == 0.0 for k, v in verdict.items() if k != "success")
    far = state.copy()
    far[:2] += 1.5  # 1.5 m or 1.5 rad away on each coordinate
    batched = env.score(torch.as_tensor(np.stack([state, state])), np.stack([state, far]))
    assert batched["success"].tolist() == [True, False]


def test_random_explorer_is_seeded_and_bounded(env):
    start = TensorDict({"state": torch.as_tensor(env.sample_state(np.random.default_rng(0)))}, [])
    first = collect_episode(env, env.make_explorer(seed=4), steps=20, start=start.clone())
    again = collect_episode(env, env.make_explorer(seed=4), steps=20, start=start.clone())
    other = collect_episode(env, env.make_explorer(seed=5), steps=20, start=start.clone())
    for key in ("action", "state", "proprio", "pixels"):
        assert torch.equal(first[key], again[key]), key
    assert not torch.equal(first["action"], other["action"])
    actions = first["action"][:-1]
    assert actions.abs().max() <= 1.0 and actions.std(0).min() > 0.4  # uniform on [-1, 1]: std 0.58
    env.set_seed(11)
    start = env.reset()["state"]
    env.set_seed(11)
    assert torch.equal(env.reset()["state"], start)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_docstring_examples_run(name):
    _needs(name)
    module = importlib.import_module(f"dinowm_rl.envs.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# ----------------------------------------------------------------- PointMaze

def test_pointmaze_success_is_the_papers_half_unit_in_xy(maze):
    goal = np.array([1.0, -1.0, 0.0, 0.0])
    assert maze.score(goal, np.array([1.3, -0.6, 5.0, 5.0]))["success"] is False  # 0.5 exactly: not below
    inside = maze.score(goal, np.array([1.29, -0.61, -5.0, 5.0]))
    assert inside["success"] is True and inside["pos_dist"] == pytest.approx(np.hypot(0.29, 0.39))
    assert maze.success_thresholds() == {"pos_dist": 0.5}


def test_pointmaze_random_states_cover_the_free_cells_only(maze):
    rng = np.random.default_rng(0)
    states = np.stack([maze.sample_state(rng) for _ in range(400)])
    assert all(maze.is_free(s[:2]) for s in states)
    cells = {tuple(maze.maze.cell_xy_to_rowcol(s[:2])) for s in states}
    assert cells == {(1, 1), (1, 2), (1, 3), (2, 3), (3, 1), (3, 2), (3, 3)}  # the U's seven cells
    assert np.abs(states[:, :2]).max() <= 1.5 - 0.2  # 0.2 from the outer walls
    assert np.abs(states[:, 2:]).max() <= 5.0 and states[:, 2:].std() > 2.0  # uniform velocities
    np.testing.assert_array_equal(maze.sample_state(np.random.default_rng(9)), maze.sample_state(np.random.default_rng(9)))
    pairs = [maze.sample_episode(np.random.default_rng(k)) for k in range(3)]
    assert all(not np.array_equal(start, goal) for start, goal in pairs)


def test_pointmaze_walls_stop_the_ball_and_speed_is_clipped(maze):
    # from the bottom arm's middle, push up (+y) into the U's inner wall, which starts at y = -0.5
    states, _ = _rollout(maze, np.array([0.0, -1.0, 0.0, 0.0]), [[0.0, 1.0]] * 40)
    assert states[:, 1].max() < -0.5 - 0.09  # the ball (radius 0.1) stays below the wall face
    # along the free bottom arm, full force: speed is clipped to 5 before every step
    states, _ = _rollout(maze, np.array([-1.2, -1.0, 0.0, 0.0]), [[1.0, 0.0]] * 6)
    assert states[-1, 0] > states[0, 0] > -1.2 and np.abs(states[:, 2]).max() <= 5.0 + 1.2 * 1.05


def test_pointmaze_goal_marker_is_never_drawn(maze):
    import mujoco

    maze.set_state(np.array([-1.0, 1.0, 0.0, 0.0], dtype=np.float32))
    marker = mujoco.mj_name2id(maze.model, mujoco.mjtObj.mjOBJ_SITE, "target")
    saved = maze.model.site_pos[marker].copy()
    before = maze.render()
    try:
        maze.model.site_pos[marker] = (1.0, -1.0, 0.2)  # into the view, on a free cell
        mujoco.mj_forward(maze.model, maze.data)
        np.testing.assert_array_equal(maze.render(), before)
        maze.model.site_group[marker] = 0  # the wrapper's own visible group: the marker shows
        assert not np.array_equal(maze.render(), before)
    finally:
        maze.model.site_group[marker] = 5
        maze.model.site_pos[marker] = saved
        mujoco.mj_forward(maze.model, maze.data)


def test_pointmaze_frame_is_a_top_down_view_with_x_right_and_y_up(maze):
    def ball_pixel(x, y):
        maze.set_state(np.array([x, y, 0.0, 0.0], dtype=np.float32))
        green = maze.render().astype(int)
        mask = (green[..., 1] > green[..., 0] + 40) & (green[..., 1] > green[..., 2] + 40)  # the green disc
        rows, cols = np.nonzero(mask)
        return rows.mean(), cols.mean()

    (r_top, c_left), (r_bottom, c_right) = ball_pixel(-1.0, 1.0), ball_pixel(1.0, -1.0)
    assert c_right - c_left > 8 and r_bottom - r_top > 8  # 2 maze units apart: ~11 of 28 px


def test_pointmaze_options_are_checked():
    _needs("pointmaze")
    for option, bad in (("action_max", 2.0), ("substeps", 0), ("wall_margin", 0.6), ("success_threshold", 0.0)):
        with pytest.raises(ValueError, match=f"env.{option}"):
            make_env("pointmaze", render_size=8, **{option: bad})


# ------------------------------------------------------------------- Reacher

def test_reacher_success_needs_both_joints_within_a_sixth_of_a_radian(reacher):
    assert reacher.success_threshold == pytest.approx(1 / 6)
    goal = np.array([0.5, -1.0, 0.0, 0.0])
    near = np.array([0.5 + 0.16, -1.0 - 0.16, 3.0, -3.0])  # velocities do not count
    assert reacher.score(goal, near)["success"] is True
    for joint in (0, 1):  # either joint alone over the threshold fails
        off = goal.copy()
        off[joint] += 0.17
        verdict = reacher.score(goal, off)
        assert verdict["success"] is False and max(verdict["shoulder_dist"], verdict["wrist_dist"]) == pytest.approx(0.17)
    # angles wrap: -pi + 0.05 is 0.1 from pi - 0.05
    wrapped = reacher.score(np.array([np.pi - 0.05, 0.0, 0, 0]), np.array([-np.pi + 0.05, 0.0, 0, 0]))
    assert wrapped["success"] is True and wrapped["shoulder_dist"] == pytest.approx(0.1)


def test_reacher_threshold_keeps_the_fingertip_within_reacher_easys_radius(reacher):
    import mujoco

    finger = mujoco.mj_name2id(reacher.model, mujoco.mjtObj.mjOBJ_GEOM, "finger")

    def fingertip(q):
        reacher.set_state(np.array([*q, 0.0, 0.0], dtype=np.float32))
        return reacher.data.geom_xpos[finger, :2].copy()

    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        goal = reacher.sample_state(rng)[:2]
        error = rng.choice([-1, 1], size=2) * 0.999 * reacher.success_threshold  # a corner of the box
        worst = max(worst, np.linalg.norm(fingertip(goal + error) - fingertip(goal)))
    assert 0.04 < worst < 0.06  # reacher-easy: target radius 0.05 + finger radius 0.01


def test_reacher_random_poses_are_at_rest_within_the_joint_ranges(reacher):
    rng = np.random.default_rng(0)
    states = np.stack([reacher.sample_state(rng) for _ in range(300)])
    assert states[:, 0].min() >= -np.pi and states[:, 0].max() < np.pi and np.ptp(states[:, 0]) > 5.5
    limit = np.deg2rad(160)
    assert np.abs(states[:, 1]).max() <= limit + 1e-6 and np.ptp(states[:, 1]) > 4.5
    assert np.all(states[:, 2:] == 0)


def test_reacher_torques_turn_the_joints_and_the_shoulder_wraps(reacher):
    states, _ = _rollout(reacher, np.array([3.0, 0.0, 0.0, 0.0]), [[1.0, 0.0]] * 15)
    assert states[-1, 0] < 0  # turned past pi, wrapped to the negative side
    assert np.abs(states[:, 0]).max() <= np.pi + 1e-6
    travelled = np.sum(np.abs(np.diff(np.unwrap(np.r_[3.0, states[:, 0]]))))
    assert 0.5 < travelled < 1.5  # up to ~5 rad/s after ~0.2 s of spin-up, 0.3 s in all
    states, _ = _rollout(reacher, np.zeros(4), [[0.0, -1.0]] * 5)
    assert states[-1, 1] < -0.3  # the wrist turns the way of its torque


def test_reacher_proprio_is_continuous_across_the_wrap(reacher):
    a = reacher._proprio(np.array([np.pi - 1e-3, 0.5, 1.0, -1.0], dtype=np.float32))
    b = reacher._proprio(np.array([-np.pi + 1e-3, 0.5, 1.0, -1.0], dtype=np.float32))
    assert a.shape == (5,) and a.dtype == np.float32 and np.abs(a - b).max() < 3e-3
    np.testing.assert_allclose(a[2:], [0.5, 1.0, -1.0])


def test_reacher_target_sphere_is_never_drawn(reacher):
    import mujoco

    target = mujoco.mj_name2id(reacher.model, mujoco.mjtObj.mjOBJ_GEOM, "target")
    saved = reacher.model.geom_pos[target].copy()
    reacher.set_state(np.array([0.0, 0.0, 0.0, 0.0], dtype=np.float32))
    before = reacher.render()
    try:
        reacher.model.geom_pos[target] = (0.0, 0.15, 0.01)  # in the open, away from the arm
        mujoco.mj_forward(reacher.model, reacher.data)
        np.testing.assert_array_equal(reacher.render(), before)
        reacher.model.geom_group[target] = 0  # the suite's own group: the target shows
        assert not np.array_equal(reacher.render(), before)
    finally:
        reacher.model.geom_group[target] = 5
        reacher.model.geom_pos[target] = saved
        mujoco.mj_forward(reacher.model, reacher.data)


# ---------------------------------------------- end to end (one tiny recipe run)
def test_end_to_end_tiny_recipe_run(tmp_path):
    """END TO END: generate, encode, train and plan on PointMaze through recipes/dinowm.py (~30 s of CPU)."""
    name = "pointmaze"
    _needs(name)
    from helpers import load_recipe, tiny_config

    # one collecting process: spawning workers costs more than these 6 tiny episodes
    results = load_recipe("dinowm").run(tiny_config(tmp_path, f"env={name}", "eval.video_episodes=0", "data.workers=1"))
    assert results["env"] == name and results["goal_source"] == "random" and results["n_episodes"] == 2
    assert 0.0 <= results["success_rate"] <= 1.0 and 0.0 <= results["oracle_success_rate"] <= 1.0
    distances = set(make_env(name, render_size=8).success_thresholds())
    assert all(ep["source_episode"] == -1 and distances <= set(ep) for ep in results["episodes"])
