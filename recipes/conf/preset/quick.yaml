# @package _global_
# CPU smoke scale: the whole pipeline on 2 cores in minutes. Shrinks, with respect to `paper`:
# frames 64 px and encoder input 56 px (16 patches instead of 196), untrained encoder weights
# (nothing can be downloaded here), 100 short trajectories, a 2-block predictor, 3 epochs,
# CEM 64 samples x 4 iterations, 20 evaluation episodes. results.json repeats this note.
preset:
  name: quick
  note: "CPU smoke scale: 56 px / 16 patches, UNTRAINED encoder, 100 x 60-step trajectories, 2-block predictor, 3 epochs, CEM 64x4, 20 episodes"
env:
  render_size: 64
encoder:
  resolution: 84
  weights: random
data:
  n_episodes: 200
  steps: 60
model: {history: 3, depth: 2, heads: 4, dim_head: 32, mlp_dim: 256}
train: {epochs: 5, batch_size: 32, lr_predictor: 5.0e-4, checkpoint_every: 200}
planner: {horizon: 5, num_candidates: 64, top_k: 8, optim_steps: 4, precision: bf16}
eval: {n_episodes: 20, budget: 50, parallel: 10, video_episodes: 4}
