# MPPI: the mean moves to the average of the samples weighted by softmax(return / temperature), with
# the temperature scaled by each row's spread of weighted returns (temperature_scale: spread), computed
# stably (finite for any reward scale); the std is refitted to the weighted samples. Sizes as cem's (the preset's `preset.search`).
name: mppi
horizon: ${oc.select:preset.search.horizon,5}          # action tokens per plan
num_candidates: ${oc.select:preset.search.num_candidates,300} # samples per iteration
optim_steps: ${oc.select:preset.search.optim_steps,30}     # MPPI iterations per plan
temperature: 0.3    # softmax temperature: small -> argmax, large -> plain average (with spread: the worst weighted sample gets exp(-1/0.3) = 0.04 of the best one's weight)
temperature_scale: spread  # spread: a fraction of the weighted returns' spread (best - worst), scale-free; reward: temperature in reward units
noise_std: 1.0      # sampling std (normalised action units); the initial one with update_std
update_std: true    # refit the std to the weighted samples after each iteration (a fixed std cannot converge finely)
min_std: 0.01       # lower bound of the refitted std
top_k: ${oc.select:preset.search.top_k,null}         # weight only the best top_k samples (1 = argmax); null weights all of them
warm_start: true    # start from the previous plan, shifted by the actions executed
