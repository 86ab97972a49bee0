# @package _global_
# Scenario (iii): DDPG (trained on the nominal plant, or loaded from the cache), η ≡ 1.
scenario:
  name: ddpg
  controllers: [ddpg]
