# @package _global_
# CPU smoke scale: the whole pipeline on 2 cores in minutes. Shrinks, with respect to `paper`:
# 64 px frames, untrained encoder weights (nothing can be downloaded here), 200 x 60-step
# trajectories, a 2-block predictor, 20 epochs at the predictor lr of the authors' code (5e-4; the
# paper says 5e-5), CEM horizon 3 (not 5: with MPC replanning it reached the goal more often at
# equal cost, 0.15 vs 0.05), 96 samples x 5 iterations (bf16 where the CPU has it natively, else
# fp32), 50 evaluation episodes (the paper's count), the simulator oracle on the first 10 of them.
# The encoder is an UNTRAINED ResNet-18 (its pooled 512-d feature, 64 px input), not an untrained
# DINOv2: timm's DINOv2 starts its LayerScale at 1e-5, so untrained it is a per-patch linear
# projection plus LayerNorm, whose latent distance to a goal does not rank states (docs/evaluation.md
# section 7b measures both: on PushT the quick success went from 0.10 to 0.50 on the tuning
# episodes). `encoder=dinov2_vits14` gives the earlier quick encoder (84 px, 36 patches, 4 epochs were
# its budget). All of it was chosen on the episodes of eval.seed=0 (the tuning set); the reported
# figure uses the default eval.seed=1000, episodes never used for tuning.
# The encoder is chosen per env (encoder/quick/<env>.yaml: a new env adds one): the untrained ResNet-18
# everywhere but PushT, whose quick run is medium's model on a coarser pixel token at quick's planner
# (env_preset/pusht_quick.yaml, model_env_preset/*_pusht_quick.yaml; docs/evaluation.md section 7k). `encoder=NAME`
# still wins.
# results.json repeats this note.
defaults:
  - override /encoder: quick/${env}
preset:
  search: {horizon: 3, num_candidates: 96, top_k: 10, optim_steps: 5}   # every planner's sizes (planner/*.yaml read them)
  name: quick
  note: "CPU smoke scale: UNTRAINED ResNet-18 encoder (pooled, 64 px), 200 x 60-step trajectories, 2-block predictor, 20 epochs, CEM horizon 3, 96x5, bf16 where native (else fp32), 50 episodes (simulator oracle on the first 10)"
env:
  render_size: 64
encoder:
  resolution: 64     # the frames' own size (an untrained DINOv2 via encoder=dinov2_vits14 needs a multiple of 14: 56 or 84)
  weights: random
data:
  n_episodes: 200
  steps: 60
model: {history: 3}   # the model's own sizes: model_preset/<model>_quick.yaml
train: {epochs: 20, batch_size: 32, lr_predictor: 5.0e-4, checkpoint_every: 200}
eval: {n_episodes: 50, oracle_episodes: 10, budget: 50, parallel: 10, video_episodes: 4, precision: auto}   # bf16 only where the CPU has it natively
