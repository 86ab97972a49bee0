# @package _global_
# AC under packet loss (p_bar 0.3 unless overridden).
scenario:
  name: ac_loss
  controllers: [ac]
p_bar: 0.3
