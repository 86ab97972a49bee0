# @package _global_
# python report.py experiment=learners (make report-learners): is RL's fragility under loss and
# switching inherent, or an artefact of one recipe trained on the nominal plant? Every learner of
# `learners.algos` is trained on every distribution of `learners.distributions` for each seed of
# seeds, then evaluated on the Table-1 grid with loss (α2 = 1..20 × p̄ × 5 t_d × 3 x0, p̄ > 0
# over eval.n_seeds channel seeds) and on the nominal plant; AQC and AC on the same grid beside them.
experiment: learners
scenario:
  name: learners
  controllers: [aqc, ac]
p_bar: [0.0, 0.15, 0.3, 0.6]
alpha2: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]   # the learners' training seeds
train:
  ensemble: true       # each row's seeds train as one fused ensemble (restarts per member), two rows at a time
eval:
  n_seeds: 10
  trajectories: false
  tb_traces: 0
learners:
  algos: [ddpg, td3, sac]
  # nominal: the paper's plant; alpha2: switch to α2 ~ U(learners.alpha2) at t_d ~ U{10..30};
  # alpha2_loss: and p̄ ~ U(learners.p_bar); alpha2_loss_ack: and the ack observation
  distributions: [nominal, alpha2, alpha2_loss, alpha2_loss_ack]
  alpha2: [1, 5]
  p_bar: [0, 0.3]
  edge_p_bar: 0.0        # the Table-1 α2 edge is read at this p̄ (η ≡ 1)
  at_alpha2: 2           # P(✓) is read at this α2 for every p̄ > 0 of the grid
  # row families beyond algos × distributions: label → {algos, distributions, overrides} (issue #25).
  # history4/16: memory, the learner observes its last k [x, η, ηv] (algo.history = k, CatFrames);
  # residual: AQC as a prior, u = u_AQC + π with |π| ≤ algo.residual_bound, AQC adapting in the loop;
  # recurrent: an LSTM memory of 25 units over [x, η, ηv] (algo.recurrent, SAC's recurrent form)
  variants:
    history4: {algos: [sac, ddpg], distributions: [alpha2_loss], overrides: [algo.history=4]}
    history16: {algos: [sac], distributions: [alpha2_loss], overrides: [algo.history=16]}
    residual: {algos: [sac, ddpg], distributions: [alpha2_loss], overrides: [algo.residual=aqc]}
    recurrent: {algos: [sac], distributions: [alpha2_loss], overrides: [algo.recurrent=25]}
