# Gradient descent on the action sequence through the differentiable world model
# (dinowm_rl.planners.gd.GDPlanner): random restarts optimised in one batch, projected into the
# action box after every step; the best restart is the plan. Returns whole plans
# (eval.actions_per_plan > 1 works). Model calls per plan: (optim_steps + 1) rollouts of
# `restarts` sequences (fewer with prune_every), optim_steps of them with a backward pass. Of the preset's `preset.search`
# it takes the horizon only: CEM's samples and iterations are not its restarts and gradient steps.
name: gd
horizon: ${oc.select:preset.search.horizon,5}          # action tokens per plan
restarts: 8         # random initial sequences, N(0, 1) in normalised action units, optimised together
optim_steps: 30     # gradient steps per plan (each one rollout + backward through the predictor)
lr: 0.1             # optimiser learning rate, in normalised action units
optimizer: adam     # adam | sgd
noise_std: 0.0      # std of Gaussian noise added to the actions after each step (0: plain gradient descent)
warm_start: false   # also optimise the previous plan, shifted by the executed actions, as one more restart
prune_every: 0      # every k steps keep the better half of the restarts (by their best score), down to one (0: never)
