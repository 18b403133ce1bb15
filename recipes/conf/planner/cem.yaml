# torchrl.modules.CEMPlanner, unmodified.
# Sizes: the preset's `preset.search` where it sets them, else the default after the comma.
name: cem
horizon: ${oc.select:preset.search.horizon,5}           # action tokens per plan
num_candidates: ${oc.select:preset.search.num_candidates,300}  # samples per iteration
top_k: ${oc.select:preset.search.top_k,30}            # elites
optim_steps: ${oc.select:preset.search.optim_steps,30}      # CEM iterations (paper: 30 for PushT, 10 for PointMaze/Wall)
