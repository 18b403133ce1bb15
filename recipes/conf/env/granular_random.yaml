# GranularRandom (pymunk): Granular trained with 100 particles, evaluated with fewer than half as
# many, as in the paper ("fewer than half the particles present during training"; the authors'
# scene file's alternative area 1.5 gives 29 granules). Scored by the chamfer distance.
name: granular_random
render_size: 224     # side of rendered frames in pixels
frameskip: 5         # raw actions per action token (about one push stroke; see granular.yaml)
alpha: 0.0           # proprio (pusher position) weight in the planning cost (see granular.yaml)
goal_offset: 25      # unused by random goals
goal_source: random  # start: particles scattered; goal: gathered into a random square (sample_episode)
n_particles: 100     # training data: Granular's count
action_max: 0.25     # bound of the pusher's displacement per control step, per coordinate (table units)
eval_options:        # the evaluation env only: an unseen particle count
  n_particles: 30
