# DDPG, the paper's learner (Alg. 2): OU exploration and the update settings of the `train` group.
_target_: rl_vs_aqc.training.algorithms.ddpg.DDPGConfig

name: ddpg
updates_per_frame: null    # null: train.updates_per_frame
quick_frames: 80000        # the quick preset's train.frames for this learner
quick_restart_at: 24000     # and its train.restart_at
history: 0                 # k > 0: the learner observes its last k [x, η, ηv] (algo.history=4)
