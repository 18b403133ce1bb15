# @package _global_
# CPU smoke scale: the whole pipeline on 2 cores in minutes. Shrinks, with respect to `paper`:
# frames 64 px and encoder input 84 px (36 patches instead of 196), untrained encoder weights
# (nothing can be downloaded here), 200 x 60-step trajectories, a 2-block predictor, 4 epochs
# at the predictor lr of the authors' code (5e-4; the paper says 5e-5),
# CEM horizon 3 (not 5: with MPC replanning it reached the goal more often at equal cost, 0.15 vs
# 0.05), 96 samples x 5 iterations (bf16 where the CPU has it natively, else fp32: emulated bf16 is
# several times slower), 20 evaluation episodes, the simulator oracle on the first 10 of them (on
# CPUs without native bf16 it cost more than the planner: 780 s for 20 PushT episodes). Those planner settings were
# chosen on the episodes of eval.seed=0 (the tuning set); the reported figure uses the default
# eval.seed=1000, episodes never used for tuning.
# results.json repeats this note.
preset:
  name: quick
  note: "CPU smoke scale: 84 px / 36 patches, UNTRAINED encoder, 200 x 60-step trajectories, 2-block predictor, 4 epochs, CEM horizon 3, 96x5, bf16 where native (else fp32), 20 episodes (simulator oracle on the first 10)"
env:
  render_size: 64
encoder:
  resolution: 84
  weights: random
data:
  n_episodes: 200
  steps: 60
model: {history: 3}   # the model's own sizes: model_preset/<model>_quick.yaml
train: {epochs: 4, batch_size: 32, lr_predictor: 5.0e-4, checkpoint_every: 200}
planner: {horizon: 3, num_candidates: 96, top_k: 10, optim_steps: 5}
eval: {n_episodes: 20, oracle_episodes: 10, budget: 50, parallel: 10, video_episodes: 4, precision: auto}   # bf16 only where the CPU has it natively
