# Wall (no physics library): a dot in two rooms split by a wall with a door, DINO-WM's "Wall" on the
# authors' 65 x 65 arena (wall x = 32.5, door y = 30.5, door 9 high); start and goal in different rooms.
name: wall
render_size: 224     # side of rendered frames in pixels (the arena is drawn at any size)
frameskip: 5         # raw actions per action token (paper: 5)
alpha: 1.0           # proprio weight in the planning cost (paper: 1 for Wall)
goal_offset: 25      # env steps from start to goal (only used by replay / explore goals)
goal_source: random  # env.sample_episode: start and goal uniform in different rooms (the paper's protocol)
action_max: 1.0      # bound of each action coordinate; the dot moves 2 x action (the authors' scale)
success_threshold: 4.5  # success when the xy distance to the goal is < 4.5 arena units (authors' eval_state)
door_seeking: 0.25   # share of data trajectories steering for the door; 0 = the paper's pure random walk
                     # (50-step trajectories ending in the other room: ~5 % with 0, ~23 % with 0.25)
