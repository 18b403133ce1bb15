"""Planners over ``DinoWMEnv`` (TorchRL MPC planners), chosen through `PLANNERS`."""
from dinowm_rl.planners.registry import PLANNERS, make_planner

__all__ = ["PLANNERS", "make_planner"]
