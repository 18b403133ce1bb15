# @package _global_
# DINO-WM's predictor at the medium preset: quick's (model_preset/dinowm_quick.yaml) with 4 blocks instead of 2, on
# scale-normalised pixel latents, visual and proprio errors weighed alike (docs/evaluation.md 7f, 7h, 7i).
defaults:
  - dinowm_quick
  - _self_
model: {depth: 4, latent_norm: scale, proprio_loss_weight: 1.0}
