# @package _global_
# PushT at CPU scale with five times the other envs' quick data: DINO-WM on 2 cores in about half an hour (measured
# in docs/evaluation.md sections 7h and 7i). PushT's own quick (env_preset/pusht_quick.yaml, model_env_preset/
# dinowm_pusht_quick.yaml) now shares its data and model, at a 192-d token, 10 epochs and quick's planner
# (docs/evaluation.md 7k). With respect to the other envs' `quick`: 1000 x 60-step trajectories (quick: 200), the
# weightless `pixels` encoder (the 64 px frame, blurred and pooled to one 768-d token: nothing to
# download, nothing untrained), its latents scale-normalised (model.latent_norm=scale) with the visual and
# proprio errors weighed alike (model.proprio_loss_weight=1), a 4-block predictor of quick's width (quick: 2
# blocks), a cosine lr schedule over 20 epochs, and a larger CEM: the paper's 300 samples and 30 elites,
# 10 iterations (quick: 96, 10, 5), still horizon 3. The simulator oracle, at the same planner settings, runs on
# the first 10 episodes (45 s each with 2 workers: on all 50 it would add half an hour). Chosen on the episodes
# of eval.seed=0 and 1 (the tuning sets); the reported figure uses the default eval.seed=1000.
# Built and measured for DINO-WM on PushT only: other envs and models are refused
# (preset.envs, preset.models). results.json repeats this note.
defaults:
  - override /encoder: pixels
preset:
  search: {horizon: 3, num_candidates: 300, top_k: 30, optim_steps: 10}   # every planner's sizes (planner/*.yaml read them)
  name: medium
  note: "CPU medium scale, PushT only: pixels encoder (no weights: blurred, pooled 64 px frame), 1000 x 60-step trajectories, 4-block predictor, latent_norm=scale, proprio_loss_weight=1, 20 epochs with a cosine lr, CEM horizon 3, 300x10 (30 elites), 50 episodes (simulator oracle on the first 10)"
  envs: [pusht]
  models: [dinowm]
env:
  render_size: 64
encoder:
  resolution: 64
data:
  n_episodes: 1000
  steps: 60
  workers: 2
model: {history: 3}   # the predictor's sizes and losses: model_preset/dinowm_medium.yaml
train: {epochs: 20, batch_size: 32, lr_predictor: 5.0e-4, lr_schedule: cosine, checkpoint_every: 500}
eval: {n_episodes: 50, oracle_episodes: 10, budget: 50, parallel: 10, video_episodes: 4, precision: auto}
