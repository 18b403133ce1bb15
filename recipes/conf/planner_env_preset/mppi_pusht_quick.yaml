# @package _global_
# MPPI's own options on PushT at preset=quick (horizon 3, 96 samples x 5 iterations): chosen on the 50
# tuning episodes of eval.seed=0 (docs/evaluation.md section 7m). The default temperature (0.1) and
# a fixed std averaged too little of the samples' information in 5 iterations; a lower temperature
# (0.01) was worse still. The defaults (planner/mppi.yaml) stay as they are for the other envs and
# presets. `planner.<key>=...` still wins.
planner:
  temperature: 1.0        # softmax temperature in reward units (the summed latent cost of 3 tokens)
  update_std: true        # refit the std to the weighted samples after each iteration
  warm_start: false       # every plan starts from zero mean
