# @package _global_
# DINO-WM's predictor at the paper's size: 6 blocks, 16 heads x 64, MLP 2048.
model: {depth: 6, heads: 16, dim_head: 64, mlp_dim: 2048}
