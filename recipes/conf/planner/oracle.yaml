# ORACLE (uses simulator state): torchrl.modules.CEMPlanner, unmodified, planning in the real
# simulator (dinowm_rl.simulator_env.SimulatorModelEnv) with the learned model's action tokens and
# eval.planning_cost. An upper bound of what a perfect world model reaches with this search; its
# results.json says planner_uses_simulator_state: true. Same options as planner=cem, sized
# by the preset's `preset.search` like it.
name: oracle
horizon: ${oc.select:preset.search.horizon,5}           # action tokens per plan
num_candidates: ${oc.select:preset.search.num_candidates,300}  # samples per iteration
top_k: ${oc.select:preset.search.top_k,30}            # elites
optim_steps: ${oc.select:preset.search.optim_steps,30}      # CEM iterations
