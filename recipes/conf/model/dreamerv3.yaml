# DreamerV3-style baseline from TorchRL's RSSM pieces: categorical latents, GRU belief, conv
# encoder/decoder, reconstruction + balanced KL with free bits (dinowm_rl/models/dreamerv3.py).
name: dreamerv3
history: 3          # window: H + 1 frames filtered in every training sequence
depth: 16           # conv base width
stages: 4           # stride-2 stages: frames divisible by 16 (64 px at quick)
rnn_hidden_dim: 256
hidden_dim: 256
categoricals: 16
classes: 16
kl_alpha: 0.8
free_bits: 1.0
