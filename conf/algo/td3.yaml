# TD3 through TorchRL's TD3Loss: twin critics (the paper's critic twice), target-policy smoothing,
# delayed actor and target updates, Gaussian exploration. Noise in action units (|u| ≤ train.u_max).
_target_: rl_vs_aqc.training.algorithms.td3.TD3Config

name: td3
updates_per_frame: null    # null: train.updates_per_frame
policy_delay: 2            # Fujimoto et al.: one actor (and target) update per two critic updates
expl_sigma: 0.3            # exploration std (DDPG's OU σ); the stabilizing commands are |u| ≈ |K_g x| ≤ 10
policy_noise: 0.1          # target-policy smoothing std: small, near x = 0 the commands are ≈ 0.1–1
noise_clip: 0.3            # its clip
quick_frames: 120000        # the quick preset's train.frames for this learner (the delayed actor learns at half DDPG's pace)
quick_restart_at: 36000     # and its train.restart_at
history: 0                 # k > 0: the learner observes its last k [x, η, ηv] (algo.history=4)
hidden: 25                 # the actor's hidden width h (paper); the critic's state path 2h → h, action path h
residual: null             # aqc: u = u_AQC + π, AQC's adaptation in the loop, π a correction (algo.residual=aqc)
residual_bound: 10.0       # |π| ≤ this with algo.residual: the size of the stabilizing commands |K_g x| at x0 ∈ [−2, 2]²
recurrent: 0               # no recurrent form (SAC has one: algo.recurrent)
search:                    # experiment=tune: this learner's own keys beside the shared ones (conf/experiment/tune.yaml)
  algo.expl_sigma: tag(log, interval(0.05, 2.0))     # Gaussian exploration σ, action units
  algo.policy_noise: tag(log, interval(0.02, 0.5))   # target-policy smoothing σ
