# DINOv2 ViT-B/14 patch tokens after the final norm (768-d; a larger encoder than the paper's).
defaults:
  - dinov2_vits14
  - _self_
name: dinov2_vitb14
