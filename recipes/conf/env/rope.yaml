# Rope (pymunk; the paper's NVIDIA FleX scene cannot be installed): push a 2.5-unit rope, seen from
# above, to the goal pose: the start rope turned by up to 90 degrees and shifted by up to 1 unit.
# Scored by the chamfer distance between the rope's link centres.
name: rope
render_size: 224     # side of rendered frames in pixels
frameskip: 5         # raw actions per action token (about one push stroke; the paper's 1 is a whole push)
alpha: 0.0           # proprio (pusher position) weight in the planning cost: the score ignores the pusher
goal_offset: 25      # unused by random goals
goal_source: random  # start: a random rope; goal: the same rope turned and shifted (sample_episode)
action_max: 0.25     # bound of the pusher's displacement per control step, per coordinate (table units)
# Other RopeEnv options: n_links (20), rope_length (2.5), rope_radius, stiffness, pusher_radius,
# pusher_mass, success_threshold (0.2).
