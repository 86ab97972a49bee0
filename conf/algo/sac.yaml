# SAC through TorchRL's SACLoss (v2: twin critics, no value net): a tanh-Gaussian actor on the
# paper's trunk (x → 25 tanh → loc, scale), temperature α tuned to the target entropy.
_target_: rl_vs_aqc.training.algorithms.sac.SACConfig

name: sac
updates_per_frame: 0.5     # 40k updates (the fast update, ~3 ms each) keep a seed within 5 min of one core
alpha_init: 0.1            # initial temperature
lr_alpha: 3.0e-4           # temperature learning rate (Haarnoja et al.)
target_entropy: null       # null: −m (TorchRL's "auto")
init_scale: 0.05           # initial std before the tanh: ≈ 5 action units at u_max = 100
average_actor: true        # keep a Polyak average of the actor (τ = train.tau), evaluated and kept like
                           # DDPG's target actor with train.eval_target (SACLoss keeps no target actor)
quick_frames: 80000        # the quick preset's train.frames for this learner
quick_restart_at: 24000     # and its train.restart_at
history: 0                 # k > 0: the learner observes its last k [x, η, ηv] (algo.history=4)
hidden: 25                 # the actor's hidden width h (paper); the critic's state path 2h → h, action path h
residual: null             # aqc: u = u_AQC + π, AQC's adaptation in the loop, π a correction (algo.residual=aqc)
residual_bound: 10.0       # |π| ≤ this with algo.residual: the size of the stabilizing commands |K_g x| at x0 ∈ [−2, 2]²
recurrent: 0               # H > 0: an LSTM memory of H units over [x, η, ηv] (algo.recurrent=25)
seq_len: 16                # with algo.recurrent: the sequences an update samples (steps of one plant's episode row)
burn_in: 4                 # and their first steps, which only warm the memory up from its stored state
search:                    # experiment=tune: this learner's own keys beside the shared ones (conf/experiment/tune.yaml)
  algo.alpha_init: tag(log, interval(0.01, 1.0))     # initial temperature: how much it explores at first
  algo.init_scale: tag(log, interval(0.01, 0.3))     # initial std before the tanh (× the action bound)
