# @package _global_
# Fig. 6: AQC and DDPG under i.i.d. packet loss p̄ ∈ {0.15, 0.30, 0.60} (six panels), α2 = 2,
# every t_d and x0, channel seed 0 drawn.
experiment: fig6
scenario:
  name: fig6
  controllers: [aqc, ddpg]
p_bar: [0.15, 0.3, 0.6]
alpha2: 2.0
