# @package _global_
# Which of the paper's unstated choices give its Table 1 (rl_vs_aqc/report/sensitivity.py): every
# combination of the keys below on the Table-1 grid (η ≡ 1, AQC and AC), scored against the paper's
# rows; j_min and m_phi one at a time around the defaults. The run's own evaluation is the default
# setting; the RL row scores the cached DDPG seeds of seeds (never trains).
experiment: sensitivity
scenario:
  name: sensitivity
  controllers: [aqc, ac]
p_bar: 0.0
alpha2: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
seeds: [0, 1, 2, 3, 4]
eval:
  trajectories: false
  tb_traces: 0
sensitivity:
  K0: [zero, K_g]                 # the initial gain K(0): zeros (our default) or the design's K_g
  x_div: [1.0e6, 1.0e7, 1.0e8, 1.0e9, 1.0e10, 1.0e11, 1.0e12, 1.0e13, 1.0e14, 1.0e15, 1.0e16, 1.0e17,
          1.0e18, 1.0e19, 1.0e20, .inf]   # .inf: only non-finite states diverge
  horizon: [300, 750]
  Q: [0.5, 1.0, 1.9]              # Q = q·I (m = 1)
  gamma: [0.25, 0.5, 0.75]
  tol: [0.1, 0.01]
  j_min: [-40, -20]               # one at a time, the others at their defaults
  m_phi: [5.0, 20.0]
