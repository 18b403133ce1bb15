# @package _global_
# The TD-MPC2-style baseline at the quick preset: a 128-d latent, MLP 256, 16 conv channels, and
# 5 epochs instead of the preset's 20. Chosen on PushT's tuning episodes (eval.seed=0, 50): 0.38
# after 5 epochs, 0.16 after 20; at the quick lr (5e-4) its loss rose again after epoch 9.
model: {latent_dim: 128, mlp_dim: 256, channels: 16}
train: {epochs: 5}
