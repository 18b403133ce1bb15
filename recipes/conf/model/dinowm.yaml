# DINO-WM: a causal ViT predictor over frozen-encoder patch latents (the paper's sizes).
name: dinowm
history: 3         # H, frames of context (paper: 3; Wall and deformables: 1)
depth: 6           # predictor transformer blocks
heads: 16          # attention heads
dim_head: 64       # width per head
mlp_dim: 2048      # feed-forward hidden width
dropout: 0.1
action_emb_dim: 10   # action token embedding width
proprio_emb_dim: 10  # proprio embedding width
causal_mask: true    # frame-level causal attention; false: the "no mask" ablation (earlier frames see later ones)
predict_residual: false   # predict each frame's change (next = current + output); not the paper's
proprio_loss_weight: 0.0   # 0: one MSE over every feature (the paper); w > 0: (visual MSE + w * proprio MSE) / (1 + w)
rollout_steps: 0     # frames predicted open loop from its own predictions after the teacher-forced ones, in training; 0: the paper
latent_norm: none   # none | standardize: per-feature zero mean / unit variance | scale: per-feature mean, one shared scale (fitted on training frames); not the paper's
