"""Goal-reaching environments of the paper, one file per physics family, chosen through `ENVS`."""
from dinowm_rl.envs.registry import ENVS, make_env
from dinowm_rl.envs import pusht  # noqa: F401  (registers "pusht")

__all__ = ["ENVS", "make_env"]
