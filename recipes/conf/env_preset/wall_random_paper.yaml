# @package _global_
# WallRandom at the paper's sizes (appendix, dataset table): 10240 random trajectories x 50 steps over
# the train layouts, H = 1, frameskip 5; planning as Wall's (the authors' plan_wall.yaml: CEM horizon
# 5, 300 samples, top 30, 10 iterations); 50 start/goal pairs on held-out test layouts, the fixed
# 50-step budget (see wall_paper.yaml).
data: {n_episodes: 10240, steps: 50}
env: {frameskip: 5}
model: {history: 1}
preset: {search: {horizon: 5, num_candidates: 300, top_k: 30, optim_steps: 10}}   # the planners' sizes (planner/*.yaml read them)
eval: {n_episodes: 50, budget: 50}
