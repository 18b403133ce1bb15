# DINO CLS (the paper's Table 2): the DINOv2 CLS token after the final norm, one 384-d token per frame.
defaults:
  - dinov2_vits14
  - _self_
name: dino_cls
variant: vits14      # the DINOv2 size: vits14 | vitb14 | vitl14 | vitg14, each also with _reg (registers)
