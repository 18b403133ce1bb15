# @package _global_
# iCEM's own options on PushT at preset=quick (horizon 3, 96 samples x 5 iterations): chosen on the 50
# tuning episodes of eval.seed=0 (docs/evaluation.md section 7m). At quick's 5 iterations the
# decaying population left iCEM 2/3 of CEM's samples, and the warm start (the previous plan and its
# elites, shifted) planned worse than a cold start. The defaults (planner/icem.yaml) stay the
# paper's (Pinneri et al. 2020) for the other envs and presets. `planner.<key>=...` still wins.
planner:
  population_decay: 1.0   # CEM's 96 samples at every iteration
  warm_start: false       # every plan starts from zero mean, unit std
