# R3M (the paper's Table 2): the ResNet-18 trunk of R3M (Ego4D video), pooled, one 512-d token.
name: r3m
resolution: 224      # input pixels; frames are resized to it (R3M's own: resize 256, centre crop 224)
weights: hub         # hub (the official r3m_18 model.pt, torchrl's mirror) | /path/to/model.pt | random (untrained)
mean: [0.485, 0.456, 0.406]  # fixed: R3M normalises with ImageNet statistics inside its forward
std: [0.229, 0.224, 0.225]
batch_size: 64       # frames per encoder forward when building the latent cache
cache: true          # encode every frame once to disk (false: on the fly)
