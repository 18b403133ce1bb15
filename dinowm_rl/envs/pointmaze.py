"""PointMaze: a force-actuated point mass in the U-maze (gymnasium-robotics ``PointMaze_UMaze``).

The maze and the ball are gymnasium-robotics' own: its ``point.xml`` (a 0.1-radius ball on two
slide joints, damping 1, motors of gear 100 and control range [-1, 1], 100 Hz Euler steps) with
the walls of its ``U_MAZE`` map (1 x 1 cells, centred on the origin). The control step follows
D4RL's ``maze2d`` as DINO-WM's authors run it: clip the velocity to [-5, 5], then hold the action
for ``substeps = 5`` simulation steps (20 Hz). gymnasium-robotics' wrapper is not stepped: it
holds an action for one simulation step and renders through its 480 x 480 window renderer, while
this env renders straight at ``render_size`` with :class:`mujoco.Renderer`.

The goal is an image, so the wrapper's red goal marker (the ``target`` site) is moved to a hidden
site group and never drawn; the ball is the green ``particle_site`` disc (radius 0.2).
"""
from __future__ import annotations

import contextlib
import io
import os

from dinowm_rl.envs.mujoco_env import MujocoGoalEnv  # sets MUJOCO_GL=egl unless set

import mujoco  # noqa: E402  (after mujoco_env)
import numpy as np  # noqa: E402

with contextlib.redirect_stderr(io.StringIO()):  # gymnasium-robotics prints an Adroit notice at import
    import gymnasium_robotics  # noqa: E402
    from gymnasium_robotics.envs.maze.maps import U_MAZE  # noqa: E402
    from gymnasium_robotics.envs.maze.maze_v4 import Maze  # noqa: E402

from dinowm_rl.envs.base import RandomActions, StatePolicy, goal_verdict, to_numpy  # noqa: E402

#: gymnasium-robotics' point-mass model, the agent of every PointMaze_* env.
POINT_XML = os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "point", "point.xml")
MAZE_SIZE_SCALING = 1.0  # PointMaze_UMaze's cell side
MAZE_HEIGHT = 0.4  # PointMaze_UMaze's wall height
#: D4RL / gymnasium-robotics clip the ball's velocity to this bound before every control step.
MAX_SPEED = 5.0
WALL = 1  # a wall cell in gymnasium-robotics maze maps
#: Hidden render group for the goal marker (mujoco draws site groups 0-2 by default).
HIDDEN_GROUP = 5


class PointMazeEnv(MujocoGoalEnv):
    """The U-maze point mass as a :class:`~dinowm_rl.envs.base.GoalEnv`.

    State (4,) and proprio (4,): ``[x, y, vx, vy]``, the ball's ``qpos`` and ``qvel`` (the authors'
    proprio is the whole state). Action (2,): the motor commands in [-1, 1] (forces of up to 100 N
    on a 4.2 kg ball), held for ``substeps`` simulation steps of 0.01 s. The frame is a top-down
    view of the whole maze (free camera, azimuth 90, elevation -90, as the authors' renderer).

    The state is exact: ``set_state`` clears the simulator's history, warm starts of the contact
    solver are off, and positions and velocities are rounded to float32 after every control step,
    so that the frame and the future of a state depend on the observed ``state`` only.

    Args:
        render_size: side of the square RGB observation ``pixels`` (S, S, 3), uint8.
        seed: seed of the generator drawing random initial states; ``None`` draws from OS entropy.
        action_max: bound of each motor command, at most 1 (the motors' control range).
        success_threshold: success when the ball is closer than this to the goal position (paper: 0.5).
        substeps: simulation steps per control step (D4RL's ``frame_skip``, 5).
        wall_margin: random states keep the ball centre at least this far (per axis) from any wall
            (the authors' 0.2: the ball's radius 0.1 plus 0.1).
        max_start_speed: random states draw each velocity coordinate uniformly in
            ``[-max_start_speed, max_start_speed]`` (the authors draw start and goal velocities
            up to 5.23, which the first step clips to 5).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> env = PointMazeEnv(render_size=32, seed=0)
        >>> start = np.array([1.0, -1.0, 0.0, 0.0], dtype=np.float32)  # the bottom-right corner
        >>> td = env.reset(TensorDict({"state": torch.as_tensor(start)}, []))
        >>> td = env.step(td.set("action", torch.tensor([0.0, 1.0])))["next"]  # push up (+y)
        >>> bool(td["state"][1] > -1.0), td["pixels"].shape
        (True, torch.Size([32, 32, 3]))
        >>> env.score(start, td["state"])["success"]
        True
        >>> env.close()
    """

    def __init__(
        self,
        render_size: int = 224,
        seed: int | None = None,
        action_max: float = 1.0,
        success_threshold: float = 0.5,
        substeps: int = 5,
        wall_margin: float = 0.2,
        max_start_speed: float = MAX_SPEED,
        **kwargs,
    ):
        if not 0 < float(action_max) <= 1.0:
            raise ValueError(f"env.action_max must be in (0, 1] (the motors' control range), got {action_max!r}")
        if not float(success_threshold) > 0:
            raise ValueError(f"env.success_threshold must be > 0, got {success_threshold!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"env.substeps must be a positive int, got {substeps!r}")
        if not 0 <= float(wall_margin) < 0.5 * MAZE_SIZE_SCALING:
            raise ValueError(f"env.wall_margin must be in [0, 0.5), got {wall_margin!r}")
        if not float(max_start_speed) >= 0:
            raise ValueError(f"env.max_start_speed must be >= 0, got {max_start_speed!r}")
        super().__init__(render_size=render_size, seed=seed, action_max=action_max, **kwargs)
        self.success_threshold = float(success_threshold)
        self.substeps = int(substeps)
        self.wall_margin = float(wall_margin)
        self.max_start_speed = float(max_start_speed)

        self.maze, xml_path = Maze.make_maze(POINT_XML, U_MAZE, MAZE_SIZE_SCALING, MAZE_HEIGHT)
        try:
            self._use_model(mujoco.MjModel.from_xml_path(xml_path))
        finally:
            os.remove(xml_path)  # the file make_maze just wrote for us (/tmp/ant_maze<time>.xml)
        goal_marker = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "target")
        self.model.site_group[goal_marker] = HIDDEN_GROUP
        # render-only: the 80 x 80 floor is drawn as a grid of this spacing (0.25 in point.xml: 10^5
        # quads); one quad per checker square gives the same pixels in half the time
        ground = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self.model.geom_size[ground, 2] = 4.0
        self._free_cells = (np.array(self.maze.maze_map, dtype=object) != WALL).astype(bool)  # (rows, cols)
        self._camera = self._top_down_camera()
        self._finish_init(action_dim=2, proprio_dim=4, state_dim=4)

    # ----------------------------------------------------------------- state
    def _apply_action(self, action: np.ndarray) -> None:
        self.data.qvel[:] = np.clip(self.data.qvel, -MAX_SPEED, MAX_SPEED)
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        self._keep_observed_precision()

    def _proprio(self, state: np.ndarray) -> np.ndarray:
        return state.copy()  # [x, y, vx, vy]

    # ---------------------------------------------------------------- frames
    def _top_down_camera(self) -> mujoco.MjvCamera:
        """A free camera above the maze centre whose view just holds the whole maze (walls included)."""
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = (0.0, 0.0, 0.0)  # gymnasium-robotics centres the maze on the origin
        camera.azimuth, camera.elevation = 90.0, -90.0
        half_side = 0.5 * MAZE_SIZE_SCALING * max(self._free_cells.shape)
        half_fov = np.deg2rad(self.model.vis.global_.fovy) / 2
        # the wall tops (z = MAZE_HEIGHT) are the widest thing seen; leave 2 % of margin
        camera.distance = MAZE_HEIGHT + 1.02 * half_side / np.tan(half_fov)
        return camera

    # ------------------------------------------------------------- the task
    def is_free(self, xy) -> bool:
        """Whether the ball centre at ``xy`` (2,) is at least ``wall_margin`` (per axis) from every wall.

        Examples:
            >>> env = PointMazeEnv(render_size=8)
            >>> env.is_free([1.0, 0.0]), env.is_free([0.0, 0.0]), env.is_free([0.6, 0.0])
            (True, False, False)
        """
        x, y = (float(v) for v in xy)
        m = self.wall_margin
        for cx, cy in ((x - m, y - m), (x - m, y + m), (x + m, y - m), (x + m, y + m)):
            row, col = self.maze.cell_xy_to_rowcol(np.array([cx, cy]))
            inside = 0 <= row < self._free_cells.shape[0] and 0 <= col < self._free_cells.shape[1]
            if not (inside and self._free_cells[row, col]):
                return False
        return True

    def sample_state(self, rng: np.random.Generator) -> np.ndarray:
        """A ball position uniform over the maze's free space (``wall_margin`` from the walls) and a
        uniform velocity in ``[-max_start_speed, max_start_speed]^2``; float32 (4,)."""
        half = 0.5 * MAZE_SIZE_SCALING * np.array(self._free_cells.shape[::-1], dtype=np.float64)  # (x, y)
        while True:  # rejection sampling; about one draw in five lands in the U
            xy = rng.uniform(-half, half)
            if self.is_free(xy):
                break
        velocity = rng.uniform(-self.max_start_speed, self.max_start_speed, size=2)
        return np.concatenate([xy, velocity]).astype(np.float32)

    def success_thresholds(self) -> dict[str, float]:
        return {"pos_dist": self.success_threshold}

    def score(self, goal_state, state) -> dict:
        """``success`` when ``pos_dist``, the xy distance of the ball to the goal, is below
        ``success_threshold`` (the paper's 0.5); velocities do not count.

        Examples:
            >>> env = PointMazeEnv(render_size=8)
            >>> env.score(np.array([-1.0, 1.0, 0.0, 0.0]), np.array([-0.5, 1.0, 4.0, -4.0]))
            {'success': False, 'pos_dist': 0.5}
        """
        goal, now = to_numpy(goal_state), to_numpy(state)
        pos_dist = np.linalg.norm(goal[..., :2] - now[..., :2], axis=-1)
        return goal_verdict(pos_dist < self.success_threshold, pos_dist=pos_dist)

    def make_explorer(self, seed: int) -> StatePolicy:
        """Uniformly random motor commands, independent at every step (the paper's "fully random"
        trajectories)."""
        return StatePolicy(RandomActions(np.random.default_rng(seed), action_dim=2, action_max=self.action_max))
