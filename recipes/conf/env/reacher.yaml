# Reacher (MuJoCo, DeepMind Control Suite reacher): match a whole-arm pose, both joint angles, given
# as an image (the suite's target sphere is hidden: it marks no goal).
name: reacher
render_size: 224     # side of rendered frames in pixels (the encoder resizes to its resolution)
frameskip: 5         # raw actions per action token (paper, appendix hyper-parameter table: 5)
alpha: 1.0           # proprio weight in the planning cost (not published for Reacher; 1 as PushT and Wall)
goal_offset: 25      # env steps from start to goal for replay/explore goals; unused by random goals
goal_source: random  # start and goal poses drawn independently (the paper's protocol)
# success_threshold defaults to 1/6 rad on both joints: then the fingertip is within reacher-easy's
# success radius (0.05 target + 0.01 finger) of its goal position.
