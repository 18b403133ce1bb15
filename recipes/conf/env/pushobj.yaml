# PushObj (pymunk): PushT with other block shapes, DINO-WM's unseen-object test. Data push the four
# "train" shapes (tetrominoes L, Z, square, I); evaluation pushes the two unseen "test" shapes (the
# T tetromino `small_tee` and `plus`); see dinowm_rl/envs/pushobj.py.
name: pushobj
render_size: 224     # side of rendered frames in pixels (the encoder resizes to its resolution)
frameskip: 5         # raw actions per action token (paper: 5)
alpha: 1.0           # proprio weight in the planning cost (as PushT)
goal_offset: 25      # env steps from start to goal (frameskip x planning horizon, as PushT)
goal_source: explore # the explorer's position after goal_offset steps from a start: reachable goals for
                     # shapes no dataset holds
shapes: train        # shapes the data are drawn from: train | test | all | a list of names
eval_options: {shapes: test}  # the evaluation env draws only shapes never seen in training
# Any constructor option of PushTEnv may be set here too, e.g. action_max, friction, pusher.
