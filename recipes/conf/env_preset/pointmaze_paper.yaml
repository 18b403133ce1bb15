# @package _global_
# PointMaze at the paper's sizes. Paper appendix: 2000 fully random trajectories of 100 steps,
# history H = 3, frameskip 5, 50 random start/goal pairs. Authors' plan_point_maze.yaml: MPC with
# CEM, horizon 5, 300 samples, top 30, 10 iterations, alpha 0 (env/pointmaze.yaml).
data: {n_episodes: 2000, steps: 100}
env: {frameskip: 5}
model: {history: 3}
preset: {search: {horizon: 5, num_candidates: 300, top_k: 30, optim_steps: 10}}   # the planners' sizes (planner/*.yaml read them)
# The authors replan until success with no cap; we give every episode a fixed 100 env steps (20
# tokens): the U-maze's longest path is ~7 units and the ball tops out at 0.25 units per step.
eval: {n_episodes: 50, budget: 100}
