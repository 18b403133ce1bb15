# @package _global_
# MPPI's own options on PushT at preset=quick (horizon 3, 96 samples x 5 iterations, top 10): chosen
# on the 50 tuning episodes of eval.seed=0 (docs/evaluation.md sections 7m and 7o). In 5 iterations
# the warm start hurt; the spread temperature 0.3 with a refitted std is also planner/mppi.yaml's
# default, written out here so that this file says every option it was tuned with. Other envs and
# presets plan with planner/mppi.yaml. `planner.<key>=...` still wins.
planner:
  temperature: 0.3          # softmax temperature, a fraction of the elites' spread of returns
  temperature_scale: spread # scale-free: the worst of the 10 weighted samples gets exp(-1/0.3) of the best's weight
  update_std: true          # refit the std to the weighted samples after each iteration
  warm_start: false         # every plan starts from zero mean
