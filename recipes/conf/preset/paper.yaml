# @package _global_
# The paper's sizes (GPU scale). The paper's PushT data are 18,500 noisy replays of expert
# demonstrations; ours come from the scripted explorer (no expert data ships here).
preset:
  search: {horizon: 5, num_candidates: 300, top_k: 30, optim_steps: 30}   # every planner's sizes (planner/*.yaml read them)
  name: paper
  note: paper sizes; data from the scripted explorer, not expert replays
# Disk: 18,500 x 101 frames stored at 196 px are ~215 GB; their latents would add ~280 GB, so
# the paper preset encodes on the fly (encoder.cache=false; cheap on a GPU).
env:
  render_size: 196
encoder:
  resolution: 196
  weights: hub
  cache: false
data:
  n_episodes: 18500
  steps: 100
model: {history: 3}   # the model's own sizes: model_preset/<model>_paper.yaml
train: {epochs: 100, batch_size: 32}
eval: {n_episodes: 50, budget: 50, parallel: 10}
