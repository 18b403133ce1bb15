# DINOv2 ViT-S/14 patch tokens after the final norm (the paper's encoder).
# The other DINOv2 sizes share these values: encoder.name=dinov2_vit{s,b,l,g}14[_reg] (see dinov2_vitb14.yaml).
name: dinov2_vits14
resolution: 196      # input pixels, a multiple of 14; 196 -> 14 x 14 = 196 patches (faithful default)
weights: hub         # hub (official torch.hub release) | /path/to/file.pth|.safetensors | random (untrained)
mean: [0.5, 0.5, 0.5]  # pixel normalisation: [-1, 1] as the reference, not ImageNet statistics
std: [0.5, 0.5, 0.5]
batch_size: 64       # frames per encoder forward when building the latent cache
cache: true          # encode every frame once to disk (false: encode each batch on the fly, for huge datasets)
