# @package _global_
# DINO-WM's predictor at the medium preset: 4 blocks (quick: 2) of quick's width (4 heads x 32, MLP 256) on
# scale-normalised pixel latents, visual and proprio errors weighed alike (docs/evaluation.md 7f, 7h, 7i).
model: {depth: 4, heads: 4, dim_head: 32, mlp_dim: 256, latent_norm: scale, proprio_loss_weight: 1.0}
