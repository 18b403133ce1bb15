# torchrl.modules.CEMPlanner, unmodified.
name: cem
horizon: 5           # action tokens per plan
num_candidates: 300  # samples per iteration
top_k: 30            # elites
optim_steps: 30      # CEM iterations (paper: 30 for PushT, 10 for PointMaze/Wall)
