defaults:
  - schema
  - _self_

model: gilbert_elliott   # two-state Markov loss, stationary loss rate p_bar (SPEC §1, beyond the paper)
burst_len: 4.0           # mean burst length in steps; needs burst_len >= p_bar/(1-p_bar)
