# @package _global_
# Reacher at the paper's sizes. Paper appendix: 3000 random trajectories of 100 steps, history
# H = 3, frameskip 5, 50 random start/goal poses. The authors publish no Reacher planner settings:
# the paper preset's CEM (horizon 5, 300 samples, top 30, 30 iterations) stays.
data: {n_episodes: 3000, steps: 100}
env: {frameskip: 5}
model: {history: 3}
# No cap in the authors' MPC; we give every episode a fixed 100 env steps (20 tokens): a joint
# turns at most ~0.1 rad per step, and a goal can be pi (shoulder) or 5.6 rad (wrist, the long way
# round its limits) away.
eval: {n_episodes: 50, budget: 100}
