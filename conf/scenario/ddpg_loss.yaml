# @package _global_
# Scenario (iv): DDPG under packet loss (p_bar 0.3 unless overridden); it never sees the ack.
scenario:
  name: ddpg_loss
  controllers: [ddpg]
p_bar: 0.3
