"""PushT physics fixes: contact friction acts, and the force-limited pusher keeps blocks out of walls."""
import numpy as np
import pytest

pytest.importorskip("pymunk")

from dinowm_rl.envs.pusht import AGENT_RADIUS, T_SHAPE, PushTEnv  # noqa: E402


def _state(agent, block, angle=0.0):
    return np.array([*agent, *block, angle, 0.0, 0.0], dtype=np.float32)


def _run(env, state, actions):
    env.set_state(state)
    for action in actions:
        env._apply_action(np.asarray(action, dtype=np.float64))
    return env.get_state()


# ------------------------------------------------------------------- friction
def test_friction_is_set_where_pymunk_reads_it():
    env = PushTEnv(render_size=16, seed=0)
    assert env.friction == 1.0  # the reference's body.friction = 1, which pymunk ignored
    shapes = [*env._block.shapes, *env._agent.shapes]
    assert len(shapes) == 3 and all(shape.friction == 1.0 for shape in shapes)
    env = PushTEnv(render_size=16, seed=0, friction=0.25)
    assert all(shape.friction == 0.25 for shape in env._block.shapes)


@pytest.mark.parametrize("pusher", ["force_limited", "kinematic"])
def test_friction_drags_the_block_along_a_sliding_contact(pusher):
    # the pusher rests on the T's top face and slides along it (+x) while pressing down (+y): only
    # friction can move the block along x; without it the contact force is normal to the face (y)
    start = _state(agent=(226.0, 240.0), block=(256.0, 256.0))
    slide = [(15.0, 6.0)] * 4
    dx = {f: _run(PushTEnv(render_size=16, friction=f, pusher=pusher), start, slide)[2] - 256.0 for f in (0.0, 1.0)}
    assert abs(dx[0.0]) < 3.0, dx
    assert dx[1.0] > 8.0, dx


def test_friction_changes_explorer_data():
    runs = {}
    for friction in (0.0, 1.0):
        env = PushTEnv(render_size=16, seed=3, friction=friction)
        runs[friction] = env.rollout(40, env.make_explorer(seed=3))["next", "state"][-1].numpy()
    assert np.linalg.norm(runs[0.0][2:4] - runs[1.0][2:4]) > 1.0 or abs(runs[0.0][4] - runs[1.0][4]) > 0.02


# -------------------------------------------------------------------- pusher
def _max_overlaps(pusher: str, trajectories: int = 20, steps: int = 60) -> tuple[float, float]:
    """Largest block-in-wall overlap and pusher-in-block depth (px) over explorer trajectories."""
    env = PushTEnv(render_size=16, seed=0, pusher=pusher)
    wall = depth = 0.0
    for k in range(trajectories):
        env.set_seed(k)
        env.reset()
        explorer = env.make_explorer(seed=k).act  # the callable under the policy; env.step's work, less TorchRL
        for _ in range(steps):
            env._apply_action(np.clip(explorer(env.get_state()), -env.action_max, env.action_max).astype(np.float64))
            s = env.get_state().astype(np.float64)
            wall = max(wall, env.wall_overlap(s))
            depth = max(depth, AGENT_RADIUS - T_SHAPE.distance(s[:2], *s[2:5]))
    return wall, depth


def test_force_limited_pusher_keeps_the_block_out_of_the_walls():
    wall, depth = _max_overlaps("force_limited")
    assert wall < 1.5 and depth < 2.0, (wall, depth)
    # the same explorer with the reference's kinematic pusher squeezes blocks deep into the walls
    # (and itself into the block)
    wall, depth = _max_overlaps("kinematic")
    assert wall > 5.0 and depth > 5.0, (wall, depth)


@pytest.mark.parametrize("speed", [20.0, 100.0])
def test_force_limited_pusher_pushes_a_free_block_as_the_kinematic_one(speed):
    start = _state(agent=(256.0, 420.0), block=(256.0, 250.0))  # below the stem, pushing up through it
    ends = [_run(PushTEnv(render_size=16, pusher=p), start, [(0.0, -speed)] * 6) for p in ("kinematic", "force_limited")]
    assert ends[0][3] < 250.0 - 10.0  # the block was pushed
    np.testing.assert_allclose(ends[1][:5], ends[0][:5], atol=2.0)


def test_force_limited_pusher_moves_in_free_space_as_the_kinematic_one():
    start = _state(agent=(150.0, 300.0), block=(380.0, 100.0))  # the pusher's square path stays clear of all
    actions = [(60.0, 0.0)] * 3 + [(0.0, 60.0)] * 3 + [(-60.0, 0.0)] * 3 + [(0.0, -60.0)]
    ends = [_run(PushTEnv(render_size=16, pusher=p), start, actions) for p in ("kinematic", "force_limited")]
    assert np.linalg.norm(ends[0][:2] - start[:2]) > 30.0  # still on its way round the square
    # the same PD motion; the dynamic pusher takes up each new velocity one physics substep later
    np.testing.assert_allclose(ends[1][:5], ends[0][:5], atol=2.0)
    np.testing.assert_allclose(ends[1][5:], ends[0][5:], atol=10.0)


def test_random_starts_keep_the_block_inside_the_walls():
    env = PushTEnv(render_size=16)
    states = [env.sample_state(np.random.default_rng(k)) for k in range(300)]
    assert max(env.wall_overlap(s) for s in states) == 0.0
    assert min(T_SHAPE.distance(s[:2], *s[2:5]) for s in states) > AGENT_RADIUS


@pytest.mark.parametrize("option, value", [("pusher", "rigid"), ("friction", -0.1)])
def test_physics_options_are_validated(option, value):
    with pytest.raises(ValueError, match=f"env.{option}"):
        PushTEnv(render_size=16, **{option: value})
