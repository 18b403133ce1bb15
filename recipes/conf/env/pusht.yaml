# PushT (pymunk): push the T and the pusher to the goal image's configuration.
name: pusht
render_size: 224     # side of rendered frames in pixels (the encoder resizes to its resolution)
frameskip: 5         # raw actions per action token (= env steps between kept frames)
alpha: 1.0           # proprio weight in the planning cost (paper: 1 for PushT)
goal_offset: 25      # env steps from start to goal (frameskip x planning horizon)
goal_source: replay  # replay: goals replayed from validation segments | random: start and goal drawn independently
# Any constructor option of PushTEnv may be set here too, e.g. action_max, friction.
