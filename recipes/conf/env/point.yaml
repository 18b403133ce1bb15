# Point (no physics library): a dot in [-1, 1]^2 moved by bounded displacements; a toy that runs
# the whole pipeline in seconds.
name: point
render_size: 64      # side of rendered frames in pixels
frameskip: 5         # raw actions per action token
alpha: 1.0           # proprio weight in the planning cost
goal_offset: 25      # env steps from start to goal (replay goals)
goal_source: random  # start and goal drawn independently (the paper's protocol for PointMaze and Wall)
action_max: 0.1      # bound of each displacement coordinate (box units)
success_threshold: 0.1  # success when the final position is closer than this to the goal
