# @package _global_
# DDPG tuned by experiment=tune (issue #25, 2026-12-24): trial 26, the best of 25 completed trials (10 of
# TPE's random start-up, 15 guided) of `python train.py -m experiment=tune algo=ddpg`, validation P(✓)
# 0.344 against the default recipe's 0.178 (docs/learners.md, "A tuned recipe"). Select it with
# algo=ddpg_tuned (learners.algos=[ddpg_tuned]); its train values apply to that run.
defaults:
- /algo/ddpg@algo
- _self_
algo:
  name: ddpg_tuned
  hidden: 100
  updates_per_frame: 1.0
train:
  batch_size: 512
  gamma: 0.9586042542742849
  lr_actor: 0.00012299544261648926
  lr_critic: 0.0009750528299355566
  noise_sigma: 0.7264096438035917
  tau: 0.0008988564401992755
