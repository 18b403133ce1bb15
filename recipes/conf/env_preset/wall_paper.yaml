# @package _global_
# Wall at the paper's sizes (appendix, dataset table): 1920 random trajectories x 50 steps, H = 1,
# frameskip 5. Planning as the authors' plan_wall.yaml: CEM horizon 5, 300 samples, top 30,
# 10 iterations (PushT uses 30); 50 start/goal pairs in different rooms. The authors' MPC runs until
# success with no cap; ours keeps the fixed 50-step budget: the shortest path at full speed takes
# 23 steps (median) to 32 (max), and the simulator-CEM oracle at these sizes succeeds as often with
# 50 steps as with 100 (8 / 10 episodes each: its failures are stuck at the wall, not out of time).
data: {n_episodes: 1920, steps: 50}
env: {frameskip: 5}
model: {history: 1}
preset: {search: {horizon: 5, num_candidates: 300, top_k: 30, optim_steps: 10}}   # the planners' sizes (planner/*.yaml read them)
eval: {n_episodes: 50, budget: 50}
