# TD-MPC2-style baseline: its own conv encoder + SimNorm latent dynamics, trained reward-free by
# latent consistency on the same windows (dinowm_rl/models/tdmpc2.py). TD-MPC2's default sizes.
name: tdmpc2
history: 3         # consistency horizon: H action tokens rolled out from the window's first frame
latent_dim: 512    # a multiple of simnorm_dim
simnorm_dim: 8
channels: 32       # conv encoder width
mlp_dim: 512
rho: 0.5           # weight of step t: rho ** t
variance_weight: 1.0    # anti-collapse (not TD-MPC2's, which has reward/value terms): VICReg variance hinge
variance_target: 0.1    # per-dim std of the encoder's latents the hinge asks for
covariance_weight: 0.0  # anti-collapse: VICReg covariance between simplices (0: off; 1.0 planned worse on PushT quick)
