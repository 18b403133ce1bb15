# DreamerV3-style baseline from TorchRL's RSSM pieces: categorical latents, GRU belief, conv
# encoder/decoder, summed pixel reconstruction + DreamerV3's KL terms (dinowm_rl/models/dreamerv3.py).
name: dreamerv3
history: 3          # window: H + 1 frames filtered in every training sequence
depth: 16           # conv base width
stages: 4           # stride-2 stages: frames divisible by 16 (64 px at quick)
rnn_hidden_dim: 256
hidden_dim: 256
categoricals: 16
classes: 16
kl_dynamics: 0.5         # DreamerV3's loss scales: 0.5 * KL(sg(posterior) || prior)
kl_representation: 0.1   #   + 0.1 * KL(posterior || sg(prior))
free_nats: 1.0           # floor of each KL summed over the categoricals (not per categorical)
unimix: 0.01             # uniform mix in every categorical
