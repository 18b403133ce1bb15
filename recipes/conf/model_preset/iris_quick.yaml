# @package _global_
# IRIS at the quick preset: its default (CPU-sized) model, trained 2 epochs instead of the preset's
# 20. It learns ~16x slower per window than DINO-WM's predictor on cached latents (it tokenizes and
# reconstructs pixels, and predicts every token: benchmarks/model_speed.py), so 2 epochs cost about
# the wall time of DINO-WM's 20 on 2 CPU cores. A training-time budget, not the paper's schedule:
# results.json records it (train.epochs); preset=paper trains every model for the same epochs.
train: {epochs: 2}
