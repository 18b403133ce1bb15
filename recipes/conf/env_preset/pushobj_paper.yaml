# @package _global_
# PushObj at the paper's sizes (appendix, dataset table): 20000 random trajectories x 100 steps over
# the four training shapes, H = 3, frameskip 5; planning as PushT's (CEM horizon 5, 300 samples,
# top 30, 30 iterations); 50 evaluation episodes on the two unseen shapes (preset=paper's rest).
data: {n_episodes: 20000, steps: 100}
env: {frameskip: 5}
model: {history: 3}
preset: {search: {horizon: 5, num_candidates: 300, top_k: 30, optim_steps: 30}}   # the planners' sizes (planner/*.yaml read them)
eval: {n_episodes: 50}
