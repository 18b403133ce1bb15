# @package _global_
# The IRIS paper's sizes (Micheli et al. 2023): 16 tokens per frame from a 512-code vocabulary of
# 512-d vectors; a 10-block, 256-wide transformer with 4 heads.
model: {grid: 4, codes: 512, code_dim: 512, channels: 64, dim: 256, depth: 10, heads: 4}
