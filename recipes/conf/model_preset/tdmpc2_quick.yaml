# @package _global_
# The TD-MPC2-style baseline at the quick preset: a 128-d latent, MLP 256, 16 conv channels.
model: {latent_dim: 128, mlp_dim: 256, channels: 16}
