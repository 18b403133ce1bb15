# Any timm vision transformer's patch tokens: encoder=timm encoder.name=timm:<model>.
name: timm:vit_small_patch16_224
resolution: null     # null: the model's pretrained input size (224 here); must be a multiple of its patch size
weights: hub         # hub (timm's pretrained release, via the Hugging Face hub) | /path/to/file.pth | random
mean: null           # null: the model's pretrained normalisation
std: null
batch_size: 64       # frames per encoder forward when building the latent cache
cache: true          # encode every frame once to disk (false: on the fly)
