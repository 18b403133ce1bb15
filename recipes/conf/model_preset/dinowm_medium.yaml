# @package _global_
# DINO-WM's predictor at the medium preset: quick's sizes (2 blocks, 4 heads x 32, MLP 256) on
# scale-normalised pixel latents, visual and proprio errors weighed alike (docs/evaluation.md 7f, 7h).
model: {depth: 2, heads: 4, dim_head: 32, mlp_dim: 256, latent_norm: scale, proprio_loss_weight: 1.0}
