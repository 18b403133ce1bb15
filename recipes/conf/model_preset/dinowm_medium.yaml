# @package _global_
# DINO-WM's predictor at the medium preset (as quick): 2 blocks, 4 heads x 32, MLP 256 (CPU smoke scale).
model: {depth: 2, heads: 4, dim_head: 32, mlp_dim: 256}
