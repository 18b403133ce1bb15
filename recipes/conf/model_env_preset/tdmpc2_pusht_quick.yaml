# @package _global_
# The TD-MPC2-style baseline on PushT at preset=quick: 1 epoch (quick elsewhere: 5, model_preset/tdmpc2_quick.yaml,
# chosen on PushT's tuning episodes with 200 trajectories). PushT's quick data is 5 times that
# (env_preset/pusht_quick.yaml), so 1 epoch takes the optimiser steps of the 5 it was chosen at.
train: {epochs: 1}
