# The same CEM as torchrl.modules.CEMPlanner, keeping its whole mean plan so that MPC can execute
# several actions per plan (eval.actions_per_plan > 1; the reference executes all 5).
defaults:
  - cem
  - _self_
name: cem_plan
warm_start: false   # start each plan from the previous one, shifted by the actions executed
init_std: 1.0       # the first iteration's std in normalised action units (torchrl's CEMPlanner: 1)
