# @package _global_
# Table 1 (α2 = 1..20 × RL, AQC, AC; ✓ = stable for every t_d and x0 with η ≡ 1) and, beyond the
# paper, the same under p̄ ∈ {0.15, 0.30, 0.60} as P(✓) over 100 channel seeds × 5 DDPG training
# seeds with 95 % Wilson intervals; robustness.png maps P(✓) over α2 × p̄. p̄ = 0 is one channel
# seed (η ≡ 1 draws nothing), the loss levels eval.n_seeds each.
experiment: table1
scenario:
  name: table1
  controllers: [ddpg, aqc, ac]
p_bar: [0.0, 0.15, 0.3, 0.6]
alpha2: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
seeds: [0, 1, 2, 3, 4]
certify: true       # certified rows beside the simulated ✓ (rl_vs_aqc/run/certify.py; certificates.json)
eval:
  n_seeds: 100
  trajectories: false
  tb_traces: 2
