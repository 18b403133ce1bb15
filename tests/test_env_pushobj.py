"""PushObj: block shapes, the shape in the state, success modulo symmetry, shape sets, the explorer,
explored goals on unseen shapes, and one tiny end-to-end run."""
import doctest
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

pytest.importorskip("pymunk")

import dinowm_rl.envs.pushobj as pushobj_module  # noqa: E402
from dinowm_rl.data.collection import collect_episode  # noqa: E402
from dinowm_rl.envs import ENVS, make_env  # noqa: E402
from dinowm_rl.envs.pushobj import SHAPE_NAMES, SHAPE_SETS, SHAPES, PushObjEnv, shape_set  # noqa: E402
from dinowm_rl.envs.pusht import AGENT_RADIUS, BlockShape  # noqa: E402

CONF = Path(__file__).resolve().parents[1] / "recipes" / "conf"


def _state(shape: str, agent=(100.0, 100.0), block=(300.0, 300.0), angle=0.3):
    return np.array([*agent, *block, angle, 0.0, 0.0, SHAPE_NAMES.index(shape)], dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    return PushObjEnv(render_size=28, seed=0, shapes="all")


def test_registered_and_passes_torchrl_checks():
    assert ENVS.get("pushobj") is PushObjEnv
    for shapes in ("train", "test"):
        env = make_env("pushobj", render_size=28, seed=0, shapes=shapes)
        check_env_specs(env)
        assert (env.action_dim, env.proprio_dim, env.state_dim) == (2, 4, 8)


# -------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name", SHAPE_NAMES)
def test_shape_outline_is_the_boundary_of_the_parts(name):
    shape = SHAPES[name]
    starts, ends, normals = shape.outline_starts, shape.outline_ends, shape.outline_normals
    perimeter = {"T": 480, "L": 400, "Z": 400, "square": 320, "I": 400, "small_tee": 400, "plus": 480}[name]
    assert np.linalg.norm(ends - starts, axis=1).sum() == pytest.approx(perimeter)
    for a, b, n in zip(starts, ends, normals):  # just outside each piece is outside, just inside is inside
        mid = (a + b) / 2
        assert shape.distance(mid + 0.5 * n, 0.0, 0.0, 0.0) == pytest.approx(0.5, abs=1e-6)
        assert shape.distance(mid - 0.5 * n, 0.0, 0.0, 0.0) == 0.0
    # the frame's origin is the centre (PushT's T keeps the reference's origin on its bar)
    assert np.allclose(shape.centroid, 0.0) or name == "T"


def test_block_shapes_are_built_from_their_parts():
    env = PushObjEnv(render_size=16, shapes=["plus"], seed=0)
    assert len(env._block.shapes) == 3 and all(s.friction == env.friction for s in env._block.shapes)
    with pytest.raises(ValueError, match="symmetry"):
        BlockShape("bad", [[(0, 0), (1, 0), (1, 1)]], symmetry=0)


def test_shape_sets_follow_the_paper():
    assert len(SHAPE_SETS["train"]) == 4 and len(SHAPE_SETS["test"]) == 2
    assert not set(SHAPE_SETS["train"]) & set(SHAPE_SETS["test"])
    assert shape_set(["I", "Z"]) == ("I", "Z")
    for bad in ("unseen", ["L", "hexagon"], []):
        with pytest.raises(ValueError, match="env.shapes"):
            PushObjEnv(render_size=16, shapes=bad)


@pytest.mark.parametrize("shapes", ["train", "test"])
def test_sample_state_draws_every_shape_of_the_set_and_valid_poses(shapes):
    env = PushObjEnv(render_size=16, shapes=shapes)
    states = [env.sample_state(np.random.default_rng(k)) for k in range(60)]
    assert {SHAPE_NAMES[int(s[7])] for s in states} == set(SHAPE_SETS[shapes])
    for s in states:
        assert s.shape == (8,) and s.dtype == np.float32
        assert env.wall_overlap(s) == 0.0
        assert SHAPES[SHAPE_NAMES[int(s[7])]].distance(s[:2], *s[2:5]) > AGENT_RADIUS
    np.testing.assert_array_equal(states[3], env.sample_state(np.random.default_rng(3)))


def test_sample_episode_pairs_share_the_shape():
    env = PushObjEnv(render_size=16, shapes="test")
    rng = np.random.default_rng(0)
    for _ in range(10):
        start, goal = env.sample_episode(rng)
        assert start[7] == goal[7] and SHAPE_NAMES[int(start[7])] in SHAPE_SETS["test"]
        assert not np.array_equal(start[:5], goal[:5]) and env.wall_overlap(goal) == 0.0


# --------------------------------------------------------------------- state
@pytest.mark.parametrize("name", SHAPE_NAMES)
def test_set_get_round_trip_for_every_shape(env, name):
    s = _state(name, agent=(50.5, 420.25), block=(223.4, 233.3), angle=-2.9)
    s[5:7] = (3.5, -7.25)
    env.set_state(s)
    np.testing.assert_allclose(env.get_state(), s, atol=1e-5)
    assert env._shape is SHAPES[name]


def test_set_state_reproduces_frames_of_a_rollout():
    env = PushObjEnv(render_size=32, seed=1, shapes="train")
    rollout = env.rollout(12, env.make_explorer(seed=1))
    for t in (0, 6, 11):
        state = rollout["next", "state"][t]
        frame = env.reset(TensorDict({"state": state}, []))["pixels"]
        assert torch.equal(frame, rollout["next", "pixels"][t])


def test_set_state_refuses_non_shape_indices(env):
    for index in (7.0, 1.5, -1.0):
        s = _state("L")
        s[7] = index
        with pytest.raises(ValueError, match=r"state\[7\]"):
            env.set_state(s)


@pytest.mark.parametrize("render_size", [28, 96])
def test_render_shape_dtype_and_shapes_differ(render_size):
    env = PushObjEnv(render_size=render_size, shapes="all")
    frames = []
    for name in ("L", "plus"):
        env.set_state(_state(name))
        frames.append(env.render())
        assert frames[-1].shape == (render_size, render_size, 3) and frames[-1].dtype == np.uint8
    assert np.abs(frames[0].astype(int) - frames[1].astype(int)).sum() > 100 * render_size


# --------------------------------------------------------------------- score
def test_success_as_pusht(env):
    goal = _state("L")
    near = goal.copy()
    near[:4] += (5.0, -5.0, 5.0, 5.0)  # |d| = 10
    near[4] += math.pi / 9 - 0.01
    assert env.score(goal, near)["success"] is True
    far = goal.copy()
    far[2] += 20.05
    out = env.score(goal, far)
    assert out["success"] is False and out["pos_dist"] > 20
    turned = goal.copy()
    turned[4] += math.pi / 2  # an L has no symmetry
    assert env.score(goal, turned)["success"] is False


@pytest.mark.parametrize("name, turn, success", [("square", math.pi / 2, True), ("plus", -math.pi / 2, True),
                                                 ("I", math.pi, True), ("Z", math.pi, True), ("Z", math.pi / 2, False),
                                                 ("small_tee", math.pi, False), ("square", math.pi / 4, False)])
def test_success_modulo_the_shapes_symmetry(env, name, turn, success):
    goal = _state(name)
    turned = goal.copy()
    turned[4] += turn
    assert env.score(goal, turned)["success"] is success


def test_score_batched_and_across_shapes(env):
    goal = np.stack([_state("square"), _state("square")])
    now = goal.copy()
    now[1, 7] = SHAPE_NAMES.index("plus")  # same pose, other shape
    out = env.score(torch.as_tensor(goal), now)
    assert out["success"].tolist() == [True, False] and out["pos_dist"].shape == (2,)


# ------------------------------------------------------------------ explorer
def test_explorer_is_deterministic_for_a_seed_and_moves_unseen_shapes():
    env = PushObjEnv(render_size=16, seed=0, shapes="test")
    runs = []
    for _ in range(2):
        env.set_seed(4)
        runs.append(collect_episode(env, env.make_explorer(seed=4), steps=30))
    assert torch.equal(runs[0]["state"], runs[1]["state"]) and torch.equal(runs[0]["pixels"], runs[1]["pixels"])
    moved = 0
    for k in range(6):
        env.set_seed(k)
        states = env.rollout(40, env.make_explorer(seed=k))["next", "state"].numpy()
        moved += env.object_moved(states[0], states[-1])
        assert np.all(states[:, 7] == states[0, 7])  # the shape never changes within a trajectory
    assert moved >= 4


def test_explored_goals_on_unseen_shapes_are_reachable():
    from dinowm_rl.evaluation.protocol import draw_eval_episodes

    env = PushObjEnv(render_size=16, seed=0, shapes="test")
    episodes = draw_eval_episodes("explore", env, 4, seed=2, goal_offset=25)
    for ep in episodes:
        assert ep.goal_state[7] == ep.start_state[7] and SHAPE_NAMES[int(ep.start_state[7])] in SHAPE_SETS["test"]
        assert env.score(ep.goal_state, ep.start_state)["pos_dist"] > 0


def test_env_yaml_trains_on_train_shapes_and_evaluates_on_test_shapes():
    conf = yaml.safe_load((CONF / "env" / "pushobj.yaml").read_text())
    assert conf["name"] == "pushobj" and conf["goal_source"] == "explore"
    assert conf["shapes"] == "train" and conf["eval_options"] == {"shapes": "test"}
    for preset in ("quick", "paper"):
        assert (CONF / "env_preset" / f"pushobj_{preset}.yaml").read_text().startswith("# @package _global_")


def test_doctests():
    result = doctest.testmod(pushobj_module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# --------------------------------------------------------------- end to end
def test_end_to_end_pushobj_trains_on_train_shapes_and_plans_on_unseen_shapes(tmp_path):
    """END-TO-END (tiny sizes): the recipe on pushobj with its yaml's goal_source and eval_options."""
    from helpers import load_recipe, tiny_config, tiny_settings

    from dinowm_rl import pipeline
    from dinowm_rl.data.dataset import TrajectoryDataset

    overrides = ("env=pushobj", "eval.video_episodes=0")
    results = load_recipe("dinowm").run(tiny_config(tmp_path, *overrides))
    assert results["env"] == "pushobj" and results["goal_source"] == "explore" and results["n_episodes"] == 2
    assert 0.0 <= results["success_rate"] <= 1.0
    settings = tiny_settings(tmp_path, *overrides)
    data_shapes = {SHAPE_NAMES[int(i)] for i in TrajectoryDataset(settings.data.dir).states[:, 7].tolist()}
    assert data_shapes <= set(SHAPE_SETS["train"])
    assert pipeline.make_eval_env(settings).shapes == SHAPE_SETS["test"]
