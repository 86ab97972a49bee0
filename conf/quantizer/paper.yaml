# Time-varying logarithmic quantizer (SPEC §2): M1 = 1, M2 in {1 + a_hat mu^j : j_min <= j <= j_max}.
defaults:
  - schema
  - _self_

a_hat: 3.0
mu: 1.3
m_phi: 10.0      # M2 < M_phi, so j_max = 4
j_min: -30       # finest level (not given in the paper)
rule: auto       # auto: AQC uses (eq:sector_condition), DDPG the trajectory rule; fixed: M2 = fixed_m2
fixed_m2: null
enabled: true    # false: the quantizer-free ablation, v = u for every controller in the evaluation
                 # (AQC's law is then AC's; training keeps the quantizer)
