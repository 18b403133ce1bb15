# The quick preset's encoder on point: the untrained ResNet-18 (pooled 512-d, 64 px: preset/quick.yaml sets the rest).
defaults:
  - /encoder/resnet18@_here_
  - _self_
