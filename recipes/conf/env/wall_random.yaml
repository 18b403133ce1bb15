# WallRandom: Wall with the wall and door positions drawn per episode (DINO-WM's unseen-configuration
# test). Data use the "train" layouts, evaluation the disjoint "test" layouts: the layouts with wall
# x in test_wall_x AND door y in test_door_y (153 of the 1125-layout grid; see wall.layout_grid).
name: wall_random
render_size: 224     # side of rendered frames in pixels
frameskip: 5         # raw actions per action token (paper: 5)
alpha: 1.0           # proprio weight in the planning cost (paper: 1 for Wall)
goal_offset: 25      # env steps from start to goal (only used by replay / explore goals)
goal_source: random  # env.sample_episode: one test layout, start and goal in different rooms
action_max: 1.0      # bound of each action coordinate; the dot moves 2 x action (the authors' scale)
success_threshold: 4.5  # success when the xy distance to the goal is < 4.5 arena units
door_seeking: 0.25   # share of data trajectories steering for the door; 0 = pure random walk
layouts: train       # layouts the training data are drawn from: train | test | all
test_wall_x: [28.5, 36.5]  # held-out block of the layout grid (inclusive ranges, arena units)
test_door_y: [24.5, 40.5]
eval_options: {layouts: test}  # the evaluation env draws only layouts never seen in training
