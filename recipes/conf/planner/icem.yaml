# iCEM (Pinneri et al. 2020): CEM with coloured noise, elites kept across iterations and plans,
# a decaying population and a warm start. Sizes as cem's (the preset's `preset.search`); the decay makes it ~3.5x cheaper.
name: icem
horizon: ${oc.select:preset.search.horizon,5}              # action tokens per plan
num_candidates: ${oc.select:preset.search.num_candidates,300}     # samples at the first iteration
top_k: ${oc.select:preset.search.top_k,30}               # elites refitting mean/std, in [2, num_candidates]
optim_steps: ${oc.select:preset.search.optim_steps,30}         # iterations per plan
noise_beta: 2.0         # coloured noise exponent along time (power ~ 1/f^beta): 0 white, paper 2-3
keep_elites: 0.3        # fraction of the elites carried to the next iteration and, shifted, the next plan
population_decay: 0.8   # samples at iteration i: max(num_candidates * decay^i, 2 * top_k); 1 keeps it fixed
min_std: 0.01           # lower bound of the sampling std (no collapse to zero variance)
warm_start: true        # start from the previous plan (and its elites), shifted by the actions executed
