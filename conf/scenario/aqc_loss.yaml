# @package _global_
# Scenario (ii): AQC under packet loss (p_bar 0.3 unless overridden).
scenario:
  name: aqc_loss
  controllers: [aqc]
p_bar: 0.3
