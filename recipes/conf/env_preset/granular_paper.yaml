# @package _global_
# granular at the paper's sizes (appendix, Table 11: Rope and Granular H = 1, 1000 trajectories;
# the text: 20 random pushes per trajectory; 10 evaluation instances, chamfer distance).
# Our action is a displacement per control step and a token of frameskip 5 is about one push, so
# 20 pushes are 100 steps; the budget is 20 tokens (the paper gives none for these envs).
data: {n_episodes: 1000, steps: 100}
env: {frameskip: 5}
model: {history: 1}
# the paper preset's CEM (horizon 5, 300 x 30, top 30) as for every env
eval:
  n_episodes: 10      # the paper's count for the chamfer envs
  budget: 100         # env steps = 20 tokens
  oracle: false       # CEM in the simulator at 300 x 30 x 25 steps is ~10 min per plan here
