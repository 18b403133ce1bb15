# @package _global_
# rope at the CPU smoke scale, on top of preset=quick. Shrinks with respect to rope_paper:
# 160 x 50-step trajectories (8,000 frames, 2/3 of quick's 12,000: encoding dominates) instead of
# 1000 x 100; the quick preset's encoder, predictor, epochs and CEM (96 x 5, horizon 3).
data: {n_episodes: 160, steps: 50}
env: {frameskip: 5}
model: {history: 1}   # the paper's H for the deformable envs (quick's default is 3)
eval:
  n_episodes: 10      # the paper's count for the chamfer envs (quick's default is 50)
  budget: 100         # env steps = 20 tokens, as in rope_paper
  oracle: false       # CEM in the simulator (96 x 5 x 15 steps per plan) would take ~40 min here
