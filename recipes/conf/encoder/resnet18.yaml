# ResNet-18 (the paper's Table 2): torchvision's ImageNet model, global average-pooled, one 512-d token.
name: resnet18
resolution: 224      # input pixels; any size works (the feature is pooled), 224 is ImageNet's
weights: hub         # hub (torchvision's resnet18-f37072fd.pth) | /path/to/file.pth | random (untrained)
mean: [0.485, 0.456, 0.406]  # ImageNet statistics, as the weights were trained
std: [0.229, 0.224, 0.225]
layer: 4             # the stage whose map is read: 1-4 (4: the whole trunk; widths 64, 128, 256, 512)
grid: 1              # that map average-pooled to grid x grid tokens (1: the paper's single pooled token)
batch_size: 64       # frames per encoder forward when building the latent cache
cache: true          # encode every frame once to disk (false: on the fly)
