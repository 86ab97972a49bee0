# @package _global_
# DDPG tuned by experiment=tune (issue #25, 2026-12-24): the best of 11 trials (10 of TPE's random
# start-up, 1 guided) of `python train.py -m experiment=tune algo=ddpg`, validation P(✓) 0.311 against
# the default recipe's 0.178 (docs/learners.md, "A tuned recipe"). Select it with algo=ddpg_tuned
# (learners.algos=[ddpg_tuned]); its train values apply to that run.
defaults:
- /algo/ddpg@algo
- _self_
algo:
  name: ddpg_tuned
  hidden: 100
  updates_per_frame: 1.0
train:
  batch_size: 512
  gamma: 0.9878430829489004
  lr_actor: 0.0002749527784443261
  lr_critic: 0.008050507909583707
  noise_sigma: 0.3333605423366181
  tau: 0.0009631242101685031
