# @package _global_
# Reacher at CPU smoke scale, on top of preset=quick (64 px frames, untrained 64 px ResNet-18 encoder,
# 2-block predictor, CEM horizon 3, 96 x 5, 50 episodes of 50 env steps). Shrinks for this env:
data:
  n_episodes: 150  # (quick: 200) a MuJoCo frame costs ~5-10 ms of software OpenGL, 10x PushT's
  steps: 60
  workers: 2       # collect in two processes: rendering is the bottleneck of generation
eval:
  n_episodes: 50   # the paper's count
  budget: 50       # 10 tokens; the simulator oracle reaches ~75 % of random poses within it
