# A transposed-convolution decoder (the paper's VQ-VAE-style stack, no quantisation) from frame
# latents to pixels, trained on detached latents in its own loop after the predictor (it never
# touches the predictor's gradients). The evaluate stage then draws imagination.png (validation
# trajectories: true frames above the decoded open-loop predictions), latent_error.png, and puts
# SSIM / PSNR of the decoded predictions into results.json (`imagination`).
name: transposed_conv
channels: 64       # width of the first decoder stage
epochs: 3          # passes over the training frames
batch_size: 64
lr: 3.0e-4         # Adam
trajectories: 4    # validation trajectories drawn in imagination.png and scored
steps: 5           # tokens imagined open loop per trajectory
