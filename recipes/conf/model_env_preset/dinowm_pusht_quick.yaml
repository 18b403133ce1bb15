# @package _global_
# DINO-WM on PushT at preset=quick: medium's model (model_preset/dinowm_medium.yaml: 4 blocks of quick's width,
# scale-normalised latents, visual and proprio errors weighed alike) trained 10 epochs (medium: 20) with a cosine
# lr, on env_preset/pusht_quick.yaml's 1000 trajectories and encoder/quick/pusht.yaml's 192-d pixel token. At
# quick's planner (CEM 96 x 5) it reached 0.58 and 0.58 on the tuning episodes (eval.seed=0 and 1, 100 each),
# where quick's 2-block model on 768-d tokens reached 0.52 and 0.55 (docs/evaluation.md section 7j).
defaults:
  - /model_preset/dinowm_medium@_here_
  - _self_
train: {epochs: 10, lr_schedule: cosine}
