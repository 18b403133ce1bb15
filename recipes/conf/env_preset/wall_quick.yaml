# @package _global_
# Wall on 2 CPU cores, on top of preset=quick (64 px frames, untrained 64 px ResNet-18 encoder, 2-block
# predictor, 20 epochs, CEM horizon 3 x 96 samples x 5 iterations). Shrinks with respect to
# wall_paper: 200 trajectories (paper: 1920) of the paper's 50 steps; 50 evaluation episodes
# (the paper's count). Kept: H = 1 (paper) and the 50-step budget (the simulator-CEM oracle at these search
# sizes reaches 15 / 20 goals with 50 steps and with 100; planning is most of the run's time).
data: {n_episodes: 200, steps: 50}
model: {history: 1}
eval: {n_episodes: 50, budget: 50}
