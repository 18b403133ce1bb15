# @package _global_
# PushObj on 2 CPU cores in minutes, on top of preset=quick (64 px frames, untrained 64 px ResNet-18 encoder,
# 2-block predictor, 20 epochs, CEM horizon 3 x 96 samples x 5 iterations). Shrinks with respect to
# pushobj_paper: 200 trajectories (paper: 20000) of 60 steps (paper: 100), ~50 per training shape;
# 50 evaluation episodes (the paper's count) on the two unseen shapes. Kept: H = 3, frameskip 5 (paper).
data: {n_episodes: 200, steps: 60}
env: {frameskip: 5}
model: {history: 3}
eval: {n_episodes: 50}
