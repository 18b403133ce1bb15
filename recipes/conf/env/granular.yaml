# Granular (pymunk; the paper's NVIDIA FleX scene cannot be installed): push ~100 particles, seen
# from above, into a goal square of random place and size. Scored by the chamfer distance.
name: granular
render_size: 224     # side of rendered frames in pixels (the encoder resizes to its resolution)
frameskip: 5         # raw actions per action token; a token (5 x 0.25 units) is about one push stroke.
                     # The paper's frameskip is 1 because its action is a whole push (start, end).
alpha: 0.0           # proprio (pusher position) weight in the planning cost: the score ignores the
                     # pusher, and the paper's deformable envs give the model a dummy proprio
goal_offset: 25      # unused by random goals
goal_source: random  # start: particles scattered; goal: the same particles gathered into a square (sample_episode)
n_particles: 100     # the paper's scene has ~100 granules (FleX area 5.0, pitch 0.23 -> 97)
action_max: 0.25     # bound of the pusher's displacement per control step, per coordinate (table units)
# Other GranularEnv options: particle_radius, pusher_radius, pusher_mass, success_threshold (0.15).
