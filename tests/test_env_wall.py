"""Wall and WallRandom: the GoalEnv contract, the wall physics (no tunnelling), the authors' frames,
success, start/goal pairs, held-out layouts, the explorer, and one tiny end-to-end run."""
import doctest

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from dinowm_rl.data.collection import collect_episode
from dinowm_rl.envs import make_env
from dinowm_rl.envs import wall as wall_module
from dinowm_rl.envs.wall import (BOX_HI, BOX_LO, WALL_HALF_WIDTH, RandomWallEnv, WallEnv, WallExplorer, layout_grid,
                                 move_dot, move_dots, room_of)

ENV_NAMES = ["wall", "wall_random"]
FIXED = np.array([32.5, 30.5, 4.5])  # the fixed layout: wall x in [29, 36], door y in [26, 35]


@pytest.fixture(params=ENV_NAMES)
def env(request):
    return make_env(request.param, render_size=28, seed=0)


def _state(x, y, layout=FIXED):
    return np.array([x, y, *layout], dtype=np.float32)


def _in_free_space(p, lay, tol=1e-9):
    """(N,) whether positions (N, 2) are in the box and outside the wall (layouts (N, 3))."""
    x, y = p[:, 0], p[:, 1]
    wl, wr = lay[:, 0] - WALL_HALF_WIDTH, lay[:, 0] + WALL_HALF_WIDTH
    dl, dh = lay[:, 1] - lay[:, 2], lay[:, 1] + lay[:, 2]
    in_box = np.all((p >= BOX_LO - tol) & (p <= BOX_HI + tol), axis=1)
    return in_box & ~((x > wl + tol) & (x < wr - tol) & ((y < dl - tol) | (y > dh + tol)))


# ------------------------------------------------------------------ contract
def test_torchrl_checks_dims_and_state_round_trip(env):
    check_env_specs(env)
    assert (env.action_dim, env.proprio_dim, env.state_dim) == (2, 2, 5)
    state = env.sample_state(np.random.default_rng(5))
    td = env.reset(TensorDict({"state": torch.as_tensor(state)}, []))
    np.testing.assert_array_equal(td["state"].numpy(), state)
    np.testing.assert_array_equal(td["proprio"].numpy(), state[:2])
    np.testing.assert_array_equal(env.get_state(), state)


@pytest.mark.parametrize("render_size", [28, 224])
def test_render_shape_dtype_and_the_dot_where_the_state_says(render_size):
    env = make_env("wall", render_size=render_size)
    for x, y in ((12.0, 15.0), (50.0, 45.0)):
        env.set_state(_state(x, y))
        frame = env.render()
        assert frame.shape == (render_size, render_size, 3) and frame.dtype == np.uint8
        red = (frame[..., 0] == 255) & (frame[..., 1] < 128)  # the dot's core
        rows, cols = np.nonzero(red)
        scale = render_size / 65.0
        assert abs(cols.mean() + 0.5 - x * scale) < scale and abs(rows.mean() + 0.5 - y * scale) < scale


def test_frames_at_65_px_are_the_authors_frames():
    """The authors' DotWall drawing (pixel-index coordinates, ours minus 0.5) on random layouts."""
    env = RandomWallEnv(render_size=65, layouts="all")
    rng = np.random.default_rng(0)
    grid = np.arange(65.0)
    for _ in range(20):
        state = env.sample_state(rng)
        state[:2] = rng.uniform(5, 60, 2)
        env.set_state(state)
        x, y, wall_x, door_y, _ = env.get_state().astype(np.float64) - 0.5
        gx, gy = np.meshgrid(grid, grid, indexing="xy")
        walls = (gx >= wall_x - 3) & (gx <= wall_x + 3) & ~((door_y - 4 <= gy) & (gy <= door_y + 4))
        walls[:, 4] = walls[:, 60] = walls[4, :] = walls[60, :] = True
        dot = np.exp(-((gx - x) ** 2 + (gy - y) ** 2) / (2 * 1.7**2))
        dot /= dot.max()
        expected = np.full((65, 65, 3), 255, dtype=np.uint8)
        expected[..., 1] = expected[..., 2] = 255 - (dot * 255).astype(np.uint8)
        expected[walls] = 0
        np.testing.assert_array_equal(env.render(), expected)


def test_score_on_hand_made_states(env):
    goal = _state(45.0, 20.0)
    near, far = _state(48.0, 23.0), _state(49.0, 23.0)  # 4.24 and 5.0 away
    assert env.score(goal, near) == {"success": True, "pos_dist": pytest.approx(np.hypot(3, 3))}
    assert env.score(goal, far) == {"success": False, "pos_dist": pytest.approx(5.0)}
    batch = env.score(torch.as_tensor(np.stack([goal, goal])), np.stack([near, far]))
    assert batch["success"].tolist() == [True, False]
    # only the position counts: another layout with the same position still succeeds
    assert env.score(goal, _state(45.0, 20.0, [40.5, 12.5, 4.5]))["success"] is True
    assert env.success_thresholds() == {"pos_dist": 4.5}


def test_sample_episode_puts_start_and_goal_in_different_rooms_of_one_layout(env):
    rng = np.random.default_rng(0)
    pairs = [env.sample_episode(rng) for _ in range(200)]
    starts, goals = np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
    assert starts.dtype == np.float32 and starts.shape == (200, 5)
    np.testing.assert_array_equal(starts[:, 2:], goals[:, 2:])
    assert np.all(room_of(starts) * room_of(goals) == -1)
    assert 0.3 < np.mean(room_of(starts) == -1) < 0.7  # both directions
    assert np.all(_in_free_space(starts[:, :2], starts[:, 2:]) & _in_free_space(goals[:, :2], goals[:, 2:]))
    again = env.sample_episode(np.random.default_rng(0))
    np.testing.assert_array_equal(again[0], pairs[0][0])


def test_explorer_is_deterministic_for_a_seed(env):
    runs = []
    for _ in range(2):
        env.set_seed(3)
        runs.append(collect_episode(env, env.make_explorer(seed=4), steps=30))
    for key in ("pixels", "state", "action"):
        assert torch.equal(runs[0][key], runs[1][key])
    env.set_seed(3)
    other = collect_episode(env, env.make_explorer(seed=5), steps=30)
    assert not torch.equal(other["action"], runs[0]["action"])
    actions = runs[0]["action"][:-1]
    assert (actions.abs() <= env.action_max).all() and actions.std(0).min() > 0


# ------------------------------------------------------------------ physics
def test_the_wall_blocks_outside_the_door_and_the_dot_slides():
    env = make_env("wall", render_size=16)
    env.set_state(_state(25.0, 10.0))
    for _ in range(5):  # +2, +1 per step: x stops at the wall's face x = 29, y goes on
        env._apply_action(np.array([1.0, 0.5]))
    np.testing.assert_array_equal(env.get_state()[:2], [29.0, 15.0])
    env.set_state(_state(25.0, 30.0))  # level with the door: through to the other room
    for _ in range(8):
        env._apply_action(np.array([1.0, 0.0]))
    np.testing.assert_array_equal(env.get_state()[:2], [41.0, 30.0])
    env.set_state(_state(58.0, 6.0))  # the border walls
    env._apply_action(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(env.get_state()[:2], [60.0, 5.0])


@pytest.mark.parametrize("start, move, end", [
    ((20.0, 10.0), (100.0, 0.0), (29.0, 10.0)),   # one huge step does not tunnel
    ((40.0, 50.0), (-100.0, 0.0), (36.0, 50.0)),  # nor from the right
    ((32.0, 30.0), (0.0, -100.0), (32.0, 26.0)),  # in the doorway: stopped by the door's edge
    ((27.0, 24.0), (4.0, 4.0), (29.0, 28.0)),     # hits the face below the door, slides into the opening height
    ((27.0, 28.0), (4.0, -3.0), (31.0, 26.0)),    # enters the door, then slides along its edge
    ((27.0, 28.0), (4.0, -4.0), (29.0, 24.0)),    # exactly through the door's corner: the corner is wall
])
def test_moves_by_hand(start, move, end):
    np.testing.assert_allclose(move_dot(*start, *move, *FIXED), end, atol=1e-12)


def _reference_moves(p, d, lay, substeps=400):
    """The same sliding rule by many tiny sub-moves, each kept only if it lands in free space."""
    p, step = p.copy(), d / substeps
    for _ in range(substeps):
        free = _in_free_space(p + step, lay, tol=0)
        free_x = _in_free_space(p + step * [1, 0], lay, tol=0)
        free_y = _in_free_space(p + step * [0, 1], lay, tol=0)
        step[~free & (~free_x | free_y), 0] = 0  # a blocked component stays blocked (at a corner: x)
        step[~free & ~free_y, 1] = 0
        moved = p + step
        p = np.where(_in_free_space(moved, lay, tol=0)[:, None], moved, p)
    return p


def test_random_moves_match_a_substep_reference_and_never_cross_the_wall():
    rng = np.random.default_rng(0)
    n = 1500
    lay = np.stack([rng.choice(wall_module.RANDOM_WALL_X, n), rng.choice(wall_module.RANDOM_DOOR_Y, n),
                    np.full(n, 4.5)], axis=1)
    starts = rng.uniform(BOX_LO, BOX_HI, (n, 2))
    free = _in_free_space(starts, lay)
    starts, lay, n = starts[free], lay[free], int(free.sum())
    d = rng.normal(0.0, 6.0, (n, 2))
    ends = move_dots(starts, d, lay)
    assert np.all(_in_free_space(ends, lay))
    assert np.all((np.sign(ends - starts) * np.sign(d) >= 0) & (np.abs(ends - starts) <= np.abs(d) + 1e-9))
    reference = _reference_moves(starts, d, lay)
    close = np.linalg.norm(ends - reference, axis=1) < 0.15
    assert close.mean() > 0.99, np.nonzero(~close)[0][:5]
    changed = room_of(np.c_[starts, lay]) * room_of(np.c_[ends, lay]) < 0
    assert changed.any() and np.array_equal(changed, room_of(np.c_[starts, lay]) * room_of(np.c_[reference, lay]) < 0)


def test_set_state_moves_positions_out_of_the_wall_and_refuses_bad_layouts():
    env = make_env("wall", render_size=16)
    env.set_state(_state(30.0, 10.0))
    np.testing.assert_array_equal(env.get_state()[:2], [29.0, 10.0])
    with pytest.raises(ValueError, match="wall_x"):
        env.set_state(_state(20.0, 20.0, [8.0, 30.5, 4.5]))
    with pytest.raises(ValueError, match="door_y"):
        WallEnv(render_size=16, door_y=58.0)


# ---------------------------------------------------------------- layouts
def test_train_and_test_layouts_are_disjoint_and_cover_the_grid():
    train, test = ({tuple(p) for p in layout_grid(s)} for s in ("train", "test"))
    assert len(train) == 972 and len(test) == 153 and not train & test
    assert train | test == {tuple(p) for p in layout_grid("all")}
    walls, doors = np.array(sorted(test)).T
    assert (walls.min(), walls.max(), doors.min(), doors.max()) == (28.5, 36.5, 24.5, 40.5)


def test_random_wall_draws_a_layout_per_episode_from_its_own_set_only():
    for layouts in ("train", "test"):
        env = RandomWallEnv(render_size=16, seed=0, layouts=layouts)
        allowed = {tuple(p) for p in layout_grid(layouts).astype(np.float32)}
        seen = {tuple(env.reset()["state"][2:4].tolist()) for _ in range(40)}
        seen |= {tuple(env.sample_episode(np.random.default_rng(i))[0][2:4]) for i in range(40)}
        assert len(seen) > 20 and seen <= allowed
    with pytest.raises(ValueError, match="env.layouts"):
        RandomWallEnv(render_size=16, layouts="val")
    with pytest.raises(ValueError, match="test_wall_x"):
        RandomWallEnv(render_size=16, test_wall_x=[30.0])
    with pytest.raises(ValueError, match="empty"):
        RandomWallEnv(render_size=16, layouts="test", test_wall_x=[0.0, 1.0])


# ----------------------------------------------------------------- explorer
def _rooms_changed(env, door_seeking, n=30, steps=50):
    changed = 0
    for ep in range(n):
        env.set_state(env.sample_state(np.random.default_rng(ep)))
        start = env.get_state()
        explorer = WallExplorer(np.random.default_rng(100 + ep), env.action_max, door_seeking)
        for _ in range(steps):
            env._apply_action(explorer(env.get_state()).astype(np.float64))
        changed += env.object_moved(start, env.get_state())
    return changed / n


def test_explorer_walks_smoothly_and_door_seekers_change_room():
    env = make_env("wall", render_size=8, seed=0)
    assert _rooms_changed(env, door_seeking=1.0) > 0.7
    explorer = WallExplorer(np.random.default_rng(0), env.action_max)
    env.set_state(_state(15.0, 30.0))
    actions = []
    for _ in range(40):
        actions.append(explorer(env.get_state()))
        env._apply_action(actions[-1].astype(np.float64))
    actions = np.array(actions)
    assert np.mean(np.sum(actions[1:] * actions[:-1], axis=1)) > 0.5 * np.mean(np.sum(actions**2, axis=1))


def test_doctests():
    result = doctest.testmod(wall_module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# ------------------------------------------------------------- end to end
def test_end_to_end_wall_random_trains_on_train_layouts_and_plans_on_test_layouts(tmp_path):
    """END-TO-END (tiny sizes): the recipe on wall_random with its yaml's eval_options."""
    from helpers import load_recipe, tiny_config, tiny_settings

    from dinowm_rl import pipeline
    from dinowm_rl.data.dataset import TrajectoryDataset
    from dinowm_rl.evaluation.protocol import draw_eval_episodes

    overrides = ("env=wall_random", "eval.video_episodes=0", "eval.budget=10", "eval.random_baseline=false")
    results = load_recipe("dinowm").run(tiny_config(tmp_path, *overrides))
    assert results["env"] == "wall_random" and results["goal_source"] == "random" and results["n_episodes"] == 2
    assert 0.0 <= results["success_rate"] <= 1.0 and 0.0 <= results["oracle_success_rate"] <= 1.0
    settings = tiny_settings(tmp_path, *overrides)
    train, test = ({tuple(p) for p in layout_grid(s).astype(np.float32)} for s in ("train", "test"))
    data_layouts = {tuple(s) for s in TrajectoryDataset(settings.data.dir).states[:, 2:4].tolist()}
    assert data_layouts <= train
    eval_env = pipeline.make_eval_env(settings)
    episodes = draw_eval_episodes("random", eval_env, 4, seed=settings.eval.seed)
    assert eval_env.layout_set == "test" and {tuple(ep.start_state[2:4].tolist()) for ep in episodes} <= test
