"""Environment registry: every environment of the paper is one entry here, chosen by `env.name`.

Entries are lazy: :meth:`~dinowm_rl.registry.Registry.names` lists them without importing any
simulator, and an entry's module (and optional physics package) is imported only when built.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dinowm_rl.registry import Registry

if TYPE_CHECKING:
    from dinowm_rl.envs.base import GoalEnv

#: name -> a :class:`~dinowm_rl.envs.base.GoalEnv` subclass, built as
#: ``cls(render_size: int = 224, seed: int | None = None, **options)``.
ENVS: Registry[type[GoalEnv]] = Registry("env")
ENVS.add_lazy("pusht", "dinowm_rl.envs.pusht:PushTEnv", requires=("pymunk",), pip="pip install pymunk")
ENVS.add_lazy("point", "dinowm_rl.envs.point:PointEnv")
MUJOCO = dict(pip="pip install mujoco dm-control gymnasium-robotics  (render headless with MUJOCO_GL=egl)")
ENVS.add_lazy("pointmaze", "dinowm_rl.envs.pointmaze:PointMazeEnv", requires=("mujoco", "gymnasium_robotics"), **MUJOCO)
ENVS.add_lazy("wall", "dinowm_rl.envs.wall:WallEnv")
ENVS.add_lazy("wall_random", "dinowm_rl.envs.wall:RandomWallEnv")
ENVS.add_lazy("reacher", "dinowm_rl.envs.reacher:ReacherEnv", requires=("mujoco", "dm_control"), **MUJOCO)
ENVS.add_lazy("pushobj", "dinowm_rl.envs.pushobj:PushObjEnv", requires=("pymunk",), pip="pip install pymunk")
ENVS.add_lazy("granular", "dinowm_rl.envs.granular:GranularEnv", requires=("pymunk",), pip="pip install pymunk")
ENVS.add_lazy("granular_random", "dinowm_rl.envs.granular:RandomCountGranularEnv", requires=("pymunk",),
              pip="pip install pymunk")
ENVS.add_lazy("rope", "dinowm_rl.envs.rope:RopeEnv", requires=("pymunk",), pip="pip install pymunk")


def make_env(name: str, **options: Any) -> GoalEnv:
    """Build the environment registered as ``name`` with its ``options`` (``render_size``, ``seed``, ...).

    Examples:
        >>> env = make_env("point", render_size=64, seed=0)
        >>> env.reset()["pixels"].shape
        torch.Size([64, 64, 3])
        >>> "pusht" in ENVS.names()
        True
    """
    return ENVS.get(name)(**options)
