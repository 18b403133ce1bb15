"""Reacher: DeepMind Control Suite's two-link planar arm, asked to match a whole-arm pose.

The model is the suite's own ``reacher.xml`` (read from the installed dm_control package): two
hinges (the shoulder turns freely, the wrist within +-160 degrees), damping 0.01, motors of gear
0.05 and control range [-1, 1], one 0.02 s Euler step per control step as in the suite (its
control step equals the physics step). The paper makes the task harder than the suite's: the goal
is a pose of the whole arm, both joint angles, given as an image, not a target for the fingertip.

So the suite's target sphere is never drawn (it would mark no goal), and its size, the only
difference between ``reacher-easy`` and ``reacher-hard``, plays no part; ``easy``'s 0.05 radius
only sets the success threshold below. The frame is the suite's top-down ``fixed`` camera.
"""
from __future__ import annotations

import importlib.util
import os

from dinowm_rl.envs.mujoco_env import MujocoGoalEnv  # sets MUJOCO_GL=egl unless set

import mujoco  # noqa: E402  (after mujoco_env)
import numpy as np  # noqa: E402

from dinowm_rl.envs.base import RandomActions, StatePolicy, goal_verdict, to_numpy, wrap_angle  # noqa: E402

#: The suite's model file; located without importing dm_control, which would set up its own GL.
REACHER_XML = os.path.join(importlib.util.find_spec("dm_control.suite").submodule_search_locations[0], "reacher.xml")
UPPER_ARM = 0.12  # shoulder to wrist
FOREARM = 0.12  # wrist to the fingertip's centre
#: reacher-easy counts the fingertip as arrived within target radius 0.05 + finger radius 0.01.
EASY_SUCCESS_RADIUS = 0.05 + 0.01
#: Joint errors below which the fingertip, the arm's farthest point, is surely inside that radius
#: around its goal position: it moves by at most (UPPER_ARM + FOREARM) * e_shoulder + FOREARM * e_wrist.
ANGLE_THRESHOLD = EASY_SUCCESS_RADIUS / (UPPER_ARM + FOREARM + FOREARM)  # 1/6 rad, 9.5 degrees
#: Hidden render group for the target (mujoco draws geom groups 0-2 by default).
HIDDEN_GROUP = 5


class ReacherEnv(MujocoGoalEnv):
    """DM Control's reacher arm as a :class:`~dinowm_rl.envs.base.GoalEnv` with whole-pose goals.

    State (4,): ``[shoulder, wrist, shoulder_velocity, wrist_velocity]`` (radians, rad/s), the
    suite's ``position`` and ``velocity`` observations; the freely turning shoulder is wrapped
    back into [-pi, pi] after every step. Proprio (5,): the same with the shoulder angle as its
    cosine and sine, ``[cos(shoulder), sin(shoulder), wrist, shoulder_velocity, wrist_velocity]``,
    so that it does not jump where the angle wraps (the authors ship no Reacher code; this is
    the suite's observation made continuous). Action (2,): the joint torque commands in [-1, 1]; under a full command a joint
    speeds up to about 5 rad/s (0.1 rad per step), the wrist within a few steps, the shoulder,
    which carries the whole arm, in about 20.

    The state is exact: ``set_state`` clears the simulator's history, solver warm starts are off,
    and the state is rounded to float32 after every step, so the frame and the future of a state
    depend on the observed ``state`` only.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each torque command, at most 1 (the motors' control range).
        success_threshold: success when both wrapped joint-angle errors are below it, in radians;
            the default 1/6 rad keeps the fingertip within reacher-easy's success radius (0.06)
            of its goal position, and the rest of the arm closer.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> env = ReacherEnv(render_size=32, seed=0)
        >>> start = np.zeros(4, dtype=np.float32)  # arm stretched along +x, at rest
        >>> td = env.reset(TensorDict({"state": torch.as_tensor(start)}, []))
        >>> for _ in range(5):  # full torque on the shoulder
        ...     td = env.step(td.set("action", torch.tensor([1.0, 0.0])))["next"]
        >>> td["state"].numpy().round(2), td["pixels"].shape
        (array([ 0.17, -0.1 ,  2.41, -0.8 ], dtype=float32), torch.Size([32, 32, 3]))
        >>> env.score(start, td["state"])["success"]  # the shoulder is 0.17 rad off, over 1/6
        False
        >>> env.close()
    """

    def __init__(
        self,
        render_size: int = 224,
        seed: int | None = None,
        action_max: float = 1.0,
        success_threshold: float = ANGLE_THRESHOLD,
        **kwargs,
    ):
        if not 0 < float(action_max) <= 1.0:
            raise ValueError(f"env.action_max must be in (0, 1] (the motors' control range), got {action_max!r}")
        if not 0 < float(success_threshold) <= np.pi:
            raise ValueError(f"env.success_threshold must be in (0, pi] radians, got {success_threshold!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.success_threshold = float(success_threshold)
        self._use_model(mujoco.MjModel.from_xml_path(REACHER_XML))
        self._camera = "fixed"  # the suite's top-down view
        target = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "target")
        self.model.geom_group[target] = HIDDEN_GROUP  # the goal is an image: no target marker
        wrist = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "wrist")
        self.wrist_range = tuple(float(v) for v in self.model.jnt_range[wrist])  # (-160, 160) degrees
        self._finish_init(action_dim=2, proprio_dim=5, state_dim=4)

    # ----------------------------------------------------------------- state
    def _apply_action(self, action: np.ndarray) -> None:
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data)
        # keep the float32 state that get_state shows (shoulder in [-pi, pi)), and bring the
        # frame's kinematics up to date
        if abs(self.data.qpos[0]) > np.pi:  # the same pose, one turn back
            self.data.qpos[0] = wrap_angle(self.data.qpos[0])
        self._keep_observed_precision()

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        shoulder, wrist, shoulder_velocity, wrist_velocity = state.astype(np.float64)
        return np.array([np.cos(shoulder), np.sin(shoulder), wrist, shoulder_velocity, wrist_velocity], dtype=np.float32)

    # ------------------------------------------------------------- the task
    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A random pose at rest, float32 (4,): the shoulder uniform in [-pi, pi), the wrist uniform
        over its range, as the suite's episode initialisation."""
        shoulder = rng.uniform(-np.pi, np.pi)
        wrist = rng.uniform(*self.wrist_range)
        return np.array([shoulder, wrist, 0.0, 0.0], dtype=np.float32)

    def success_thresholds(self) -> dict[str, float]:
        return {"shoulder_dist": self.success_threshold, "wrist_dist": self.success_threshold}

    def score(self, goal_state, state) -> dict:
        """``success`` when both ``shoulder_dist`` and ``wrist_dist``, the joint-angle errors wrapped
        to [0, pi], are below ``success_threshold``; velocities do not count.

        Examples:
            >>> env = ReacherEnv(render_size=8)
            >>> v = env.score(np.array([3.1, 0.0, 0, 0]), np.array([-3.1, 0.2, 0, 0]))
            >>> v["success"], round(v["shoulder_dist"], 4), round(v["wrist_dist"], 4)
            (False, 0.0832, 0.2)
        """
        error = np.abs(wrap_angle(to_numpy(goal_state)[..., :2] - to_numpy(state)[..., :2]))  # (..., 2)
        shoulder_dist, wrist_dist = error[..., 0], error[..., 1]
        success = (shoulder_dist < self.success_threshold) & (wrist_dist < self.success_threshold)
        return goal_verdict(success, shoulder_dist=shoulder_dist, wrist_dist=wrist_dist)

    def make_explorer(self, seed: int) -> StatePolicy:
        """Uniformly random torque commands, independent at every step (the paper's random data)."""
        return StatePolicy(RandomActions(np.random.default_rng(seed), action_dim=2, action_max=self.action_max))
