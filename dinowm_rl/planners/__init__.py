"""Planners over ``DinoWMEnv`` (TorchRL MPC planners), chosen through `PLANNERS`.

:class:`SequencePlanner` is the seam for planners that return whole plans (``plan``), with
warm starts and several executed actions per plan (``plan_actions``); :func:`planner_config`
validates a ``planner.*`` config section and :func:`make_planner` builds the planner.
"""
from dinowm_rl.planners.base import SequencePlanner
from dinowm_rl.planners.cem import PlanCEMPlanner
from dinowm_rl.planners.registry import PLANNERS, CEMConfig, PlanCEMConfig, PlannerEntry, make_planner, planner_config

__all__ = ["PLANNERS", "CEMConfig", "PlanCEMConfig", "PlanCEMPlanner", "PlannerEntry", "SequencePlanner",
           "make_planner", "planner_config"]
