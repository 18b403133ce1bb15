# @package _global_
# DreamerV3 at the paper preset's 196 px frames: 196 = 4 x 49, so two stride-2 conv stages
# (four would need frames divisible by 16); a 512-d belief and 32 x 32 categoricals (DreamerV3's S size).
model: {stages: 2, depth: 32, rnn_hidden_dim: 512, hidden_dim: 512, categoricals: 32, classes: 32}
