# @package _global_
# Scenario (i): AQC, eta ≡ 1.
scenario:
  name: aqc
  controllers: [aqc]
