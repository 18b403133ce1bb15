# The quick preset's encoder on PushT: the weight-free pixels encoder (the 64 px frame, blurred and pooled; nothing
# to download, nothing untrained), at a coarser grid than medium's: 8 x 8 cells blurred by 4 px, one 192-d token
# (medium: 16 x 16, 8 px, 768-d). With quick's PushT model it trains in about 60 % of the 768-d token's time for
# 0.58 / 0.58 on the tuning episodes against 0.63 / 0.60 (docs/evaluation.md section 7j); both are one override
# apart (encoder.grid=16 encoder.blur=8).
defaults:
  - /encoder/pixels@_here_
  - _self_
grid: 8
blur: 4.0
