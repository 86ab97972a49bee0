defaults:
  - schema
  - _self_

model: bernoulli     # i.i.d. eta with P(eta=0) = p_bar
burst_len: 4.0       # mean burst length, used by gilbert_elliott only
