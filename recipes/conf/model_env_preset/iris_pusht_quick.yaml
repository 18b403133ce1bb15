# @package _global_
# IRIS on PushT at preset=quick: 1 epoch (quick elsewhere: 2, model_preset/iris_quick.yaml). PushT's quick data is
# 5 times the others' (env_preset/pusht_quick.yaml): 1 epoch there is 5 of the smaller dataset's, and about twice
# the wall time of DINO-WM's 10 epochs (model_env_preset/dinowm_pusht_quick.yaml; 1.27 s against 0.063 s per step
# on 2 AMD EPYC cores), the least whole epoch. A training-time budget, not the paper's schedule: results.json
# records it.
train: {epochs: 1}
