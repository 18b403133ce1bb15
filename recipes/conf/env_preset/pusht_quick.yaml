# @package _global_
# PushT on top of preset=quick: medium's data, a coarser token of its encoder and its model, at quick's planner (docs/evaluation.md section 7j).
# With respect to the other envs' quick: the weight-free `pixels` encoder (encoder/quick/pusht.yaml: the 64 px
# frame, blurred and pooled to one 192-d token; nothing to download, nothing untrained) and 1000 x 60-step
# trajectories (quick elsewhere: 200), collected by 2 workers (the same dataset for any count). DINO-WM's own
# sizes on it are in model_env_preset/dinowm_pusht_quick.yaml, the baselines' epochs beside it. Chosen on the
# episodes of eval.seed=0 and 1 (the tuning sets); the reported figure uses the default eval.seed=1000.
preset:
  note: "CPU smoke scale on PushT: pixels encoder (no weights: the 64 px frame blurred and pooled to a 192-d token), 1000 x 60-step trajectories, DINO-WM with a 4-block predictor (latent_norm=scale, proprio_loss_weight=1), 10 epochs with a cosine lr, CEM horizon 3, 96x5, fp32 planning, 50 episodes (simulator oracle on the first 10)"
data: {n_episodes: 1000, workers: 2}   # steps: quick's 60
# Planning in fp32 on every machine (quick elsewhere: auto, bf16 where native). On a CPU with native
# avx512_bf16 (no AMX), bf16 planned this preset's small model 12 % slower than fp32 (36-37 s against
# 32-33 s for the 50 reported episodes' plans, alternated, alone) and no better on the tuning episodes
# (eval.seed=0: 0.52 against 0.54); fp32 gives the same outcomes on CPUs with and without bf16, so the
# README's line is what every CPU prints (docs/evaluation.md section 7m). eval.precision=auto or bf16 still wins.
eval: {precision: fp32}
