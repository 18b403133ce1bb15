# DINO-WM on a goal-reaching env: generate data -> encode -> train -> plan.
# Groups: env, encoder, planner, preset (scale). `preset` comes last and overrides the others.
defaults:
  - _self_
  - env: pusht
  - encoder: dinov2_vits14
  - planner: cem
  - preset: quick

seed: 0              # every random choice (data, split, init, batches, planning, eval episodes) flows from it
device: auto         # auto | cpu | cuda | cuda:N
progress: true       # tqdm progress bars on long work
out_dir: runs/${env.name}-${preset.name}-seed${seed}   # results.json, checkpoints/, video, plots
stages: [generate, encode, train, evaluate]            # drop stages to reuse earlier outputs

data:
  dir: data/${env.name}-${preset.name}-seed${seed}     # dataset folder (TorchRL memmap storage + latents/)
  n_episodes: 200    # trajectories to collect with the env's scripted explorer
  steps: 100         # actions per trajectory
  val_fraction: 0.1  # share of trajectories held out for validation and evaluation goals

model:
  history: 3         # H, frames of context (paper: 3; Wall and deformables: 1)
  depth: 6           # predictor transformer blocks
  heads: 16          # attention heads
  dim_head: 64       # width per head
  mlp_dim: 2048      # feed-forward hidden width
  dropout: 0.1
  action_emb_dim: 10   # action token embedding width
  proprio_emb_dim: 10  # proprio embedding width

train:
  epochs: 100
  batch_size: 32
  lr_predictor: 5.0e-5
  lr_embeddings: 5.0e-4   # action + proprio encoders
  weight_decay: 0.01
  grad_clip: 1.0          # 0 disables
  max_steps_per_epoch: 0  # 0 = every window once per epoch
  val_max_batches: 0      # 0 = whole validation split
  checkpoint_every: 500   # steps between mid-epoch checkpoints (0 = epoch ends only)
  resume: false           # continue from ${out_dir}/checkpoints/last.pt

eval:
  n_episodes: 50          # start/goal pairs from validation trajectories
  budget: 50              # env steps per episode (2 x goal_offset); fixed, no early stop
  actions_per_plan: 1     # action tokens executed per plan before replanning
  parallel: 10            # episodes planned together in one batch
  video_episodes: 4       # episodes shown in the video
  random_baseline: true   # also run random action tokens on the same episodes
  checkpoint: null        # world model to plan with when `train` is not a stage (null: ${out_dir}/checkpoints/last.pt)

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
  output_subdir: hydra    # the resolved config lands in ${out_dir}/hydra/
