"""Goal-reaching environments of the paper, one file per physics family, chosen through `ENVS`.

Importing this package imports no simulator: each env module loads when `make_env` first builds it.
"""
from dinowm_rl.envs.base import GoalEnv, StatePolicy
from dinowm_rl.envs.registry import ENVS, make_env

__all__ = ["ENVS", "GoalEnv", "StatePolicy", "make_env"]
