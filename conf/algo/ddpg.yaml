# DDPG, the paper's learner (Alg. 2): OU exploration and the update settings of the `train` group.
_target_: rl_vs_aqc.training.algorithms.ddpg.DDPGConfig

name: ddpg
updates_per_frame: null    # null: train.updates_per_frame
quick_frames: 80000        # the quick preset's train.frames for this learner
quick_restart_at: 24000     # and its train.restart_at
history: 0                 # k > 0: the learner observes its last k [x, η, ηv] (algo.history=4)
hidden: 25                 # the actor's hidden width h (paper); the critic's state path 2h → h, action path h
residual: null             # aqc: u = u_AQC + π, AQC's adaptation in the loop, π a correction (algo.residual=aqc)
residual_bound: 10.0       # |π| ≤ this with algo.residual: the size of the stabilizing commands |K_g x| at x0 ∈ [−2, 2]²
recurrent: 0               # no recurrent form (SAC has one: algo.recurrent)
search:                    # experiment=tune: this learner's own keys beside the shared ones (conf/experiment/tune.yaml)
  train.noise_sigma: tag(log, interval(0.05, 2.0))   # OU exploration σ, action units
