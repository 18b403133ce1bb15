# PointMaze (MuJoCo, gymnasium-robotics PointMaze_UMaze): a force-actuated ball in the U-maze, seen
# from above; the goal is an image of the ball somewhere else in the maze (goal marker hidden).
name: pointmaze
render_size: 224     # side of rendered frames in pixels (the encoder resizes to its resolution)
frameskip: 5         # raw actions per action token (paper, appendix hyper-parameter table: 5)
alpha: 0.0           # proprio weight in the planning cost (authors' plan_point_maze.yaml: 0, vision only)
goal_offset: 25      # env steps from start to goal for replay/explore goals; unused by random goals
goal_source: random  # start and goal drawn independently over the free cells (authors' random_state goals)
success_threshold: 0.5  # success when the ball ends closer than this to the goal's xy (paper: 0.5)
substeps: 5          # 0.01 s simulation steps per control step (D4RL maze2d's frame_skip, as the authors)
wall_margin: 0.2     # random states keep the ball centre this far from walls (authors' sampler: 0.2)
max_start_speed: 5.0 # random states draw each velocity uniformly in [-5, 5] (authors: 5.23, clipped to 5)
