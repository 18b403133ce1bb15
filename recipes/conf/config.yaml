# DINO-WM on a goal-reaching env: generate data -> encode -> train -> plan.
# Groups: env, encoder, model, planner, decoder, preset (scale). `preset` comes last and overrides the others;
# then its per-model, per-env, per-(model, env) and per-(planner, env) files, each over the one before.
# Every field is declared once, with its type and range, in dinowm_rl/config.py (RunConfig).
defaults:
  - dinowm_schema        # the typed schema (dinowm_rl.config.RunSchema), registered in Hydra's ConfigStore
  - _self_
  - env: pusht
  - encoder: dinov2_vits14
  - model: dinowm
  - planner: cem
  - decoder: none
  - preset: quick
  - optional model_preset: ${model}_${preset}   # per-model sizes of a preset (model_preset/<model>_<preset>.yaml)
  - optional env_preset: ${env}_${preset}   # per-env sizes of a preset (env_preset/<env>_<preset>.yaml), if any
  - optional model_env_preset: ${model}_${env}_${preset}   # one model on one env at a preset (model_env_preset/<model>_<env>_<preset>.yaml), if any
  - optional planner_env_preset: ${planner}_${env}_${preset}   # one planner's own options on one env at a preset (planner_env_preset/<planner>_<env>_<preset>.yaml), if any

seed: 0              # data, split, init and batch order flow from it (evaluation has its own eval.seed)
device: auto         # auto | cpu | cuda | cuda:N
progress: true       # tqdm progress bars on long work
out_dir: runs/${env.name}-${preset.name}-seed${seed}   # results.json, checkpoints/, video, plots
stages: [generate, encode, train, evaluate]            # drop stages to reuse earlier outputs

data:
  dir: data/${env.name}-${preset.name}-seed${seed}     # dataset folder (TorchRL memmap storage + latents/)
  n_episodes: 200    # trajectories to collect with the env's scripted explorer
  steps: 100         # actions per trajectory
  val_fraction: 0.1  # share of trajectories held out for validation and evaluation goals
  workers: 1         # processes collecting trajectories (same dataset for any count)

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
  ensemble: 1             # world models on the same data, each from its own seed; planning scores candidates in all

eval:
  seed: 1000              # evaluation episodes, planner samples, random baseline (tune presets on another one)
  n_episodes: 50          # start/goal pairs
  budget: 50              # env steps per episode (2 x goal_offset); fixed, no early stop
  actions_per_plan: 1     # action tokens executed per plan before replanning
  parallel: 10            # episodes planned together in one batch
  max_batch: 0            # episodes x candidates per predictor call; more runs in chunks, same results (0: no cap)
  parallel_envs: false    # real envs one process each (torchrl ParallelEnv) instead of SerialEnv
  video_episodes: 4       # episodes shown in the video
  random_baseline: true   # also run random action tokens on the same episodes
  visual_only: false      # also re-plan with the cost's proprio term off (env.alpha=0): what the latents carry
  perfect_predictor: true # recipes/diagnose.py: also plan on true frames scored by the model's own cost (slow for large encoders)
  precision: auto         # auto | fp32 | bf16: the world model's arithmetic while planning (auto: bf16 where native)
  mode: mpc               # mpc: replan every actions_per_plan tokens | open_loop: plan once, execute the whole plan
  oracle: true            # also plan in the real simulator (uses simulator state: an upper bound, not the method)
  oracle_workers: 0       # processes rolling the oracle's candidates out (0: one per core, up to 4; same plans)
  pessimism: 0.0          # train.ensemble > 1: cost = members' mean normalised distance + pessimism x their std
  checkpoint: null        # world model to plan with when `train` is not a stage (null: ${out_dir}/checkpoints/last.pt)

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
  output_subdir: hydra    # the resolved config lands in ${out_dir}/hydra/
