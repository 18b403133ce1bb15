# @package _global_
# PushT on 2 CPU cores within an hour: the quick preset with five times the data. Everything else
# is quick's (untrained 64 px ResNet-18 encoder, 2-block predictor, 20 epochs, CEM horizon 3,
# 96 samples x 5 iterations), so its simulator oracle plans with the same search: 1000 x 60-step
# trajectories (quick: 200), 50 evaluation episodes (quick: 20), the oracle on the first 20.
# Chosen on the episodes of eval.seed=0 (docs/evaluation.md section 7d); the reported figure
# uses the default eval.seed=1000. Sized for PushT; other envs run under it with these sizes
# (their quick env presets do not apply). results.json repeats this note.
defaults:
  - override /encoder: resnet18
preset:
  name: medium
  note: "2-core CPU scale, about an hour: UNTRAINED ResNet-18 encoder (pooled, 64 px), 1000 x 60-step trajectories, 2-block predictor, 20 epochs, CEM horizon 3, 96x5, 50 episodes (simulator oracle on the first 20)"
env:
  render_size: 64
encoder:
  resolution: 64
  weights: random
data:
  n_episodes: 1000
  steps: 60
model: {history: 3}   # the model's own sizes: model_preset/<model>_medium.yaml
train: {epochs: 20, batch_size: 32, lr_predictor: 5.0e-4, checkpoint_every: 200}
planner: {horizon: 3, num_candidates: 96, top_k: 10, optim_steps: 5}
eval: {n_episodes: 50, oracle_episodes: 20, budget: 50, parallel: 10, video_episodes: 4, precision: auto}
