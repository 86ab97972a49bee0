# @package _global_
# AQC, AC and DDPG on the same grid, side by side (the default of `python train.py`).
scenario:
  name: compare
  controllers: [aqc, ac, ddpg]
