# @package _global_
# Fig. 5: AQC and DDPG with η ≡ 1 on the switching plant (α2 = 2), every t_d and x0 (SPEC §5).
# Also evaluated for the report: the same controllers on the nominal plant (no switch).
experiment: fig5
scenario:
  name: fig5
  controllers: [aqc, ddpg]
p_bar: 0.0
alpha2: 2.0
