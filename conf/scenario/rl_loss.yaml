# @package _global_
# A learner of conf/algo/ under packet loss (p_bar 0.3 unless overridden).
scenario:
  name: rl_loss
  controllers: ["${algo.name}"]
p_bar: 0.3
