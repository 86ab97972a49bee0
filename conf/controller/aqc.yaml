# AQC / AC design (SPEC §3, Theorem 1).
defaults:
  - schema
  - _self_

gamma: 0.5     # the AQC's gamma in (0, 1)
Q: null        # m×m, 0 < Q < 2I; identity if null
R: null        # n×n, positive definite; identity if null
K0: null       # m×n initial gain; zeros if null
k_on: 1        # controller on from this step; u(0) = 0
