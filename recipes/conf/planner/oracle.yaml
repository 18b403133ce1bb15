# ORACLE (uses simulator state): torchrl.modules.CEMPlanner, unmodified, planning in the real
# simulator (dinowm_rl.simulator_env.SimulatorModelEnv) with the learned model's action tokens and
# eval.planning_cost. An upper bound of what a perfect world model reaches with this search; its
# results.json says planner_uses_simulator_state: true. Same options as planner=cem.
name: oracle
horizon: 5           # action tokens per plan
num_candidates: 300  # samples per iteration
top_k: 30            # elites
optim_steps: 30      # CEM iterations
