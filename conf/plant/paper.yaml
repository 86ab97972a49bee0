# The paper's instance (eq:simulation_system): z(k+2) + beta z(k+1) + alpha z(k) = eta b v(k).
defaults:
  - schema
  - _self_

alpha1: 1.5     # nominal alpha (spectral radius sqrt(1.5))
beta1: -0.5
b1: 0.4
beta2: -0.5     # perturbed beta; the perturbed alpha is the top-level `alpha2`
b2: 0.4
# Explicit matrices instead (then alpha2 is unused): A (n×n), B (n×m), A_w, B_w (default A, B).
A: null
B: null
A_w: null
B_w: null
