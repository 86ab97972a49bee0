# DDPG paper preset: E = 1000 episodes of at most T = 750 steps (paper), one training plant, plain
# DDPG (no mirroring, one attempt, the online actor). Only its differences from the quick preset
# (conf/train/quick.yaml, the home of every other value). Run on demand:
# `python train.py scenario=ddpg train=paper`
defaults:
  - quick
  - _self_

preset: paper
frames: 750000           # E × T = 1000 × 750
n_envs: 1                # one plant, as in the paper
episode_len: 750         # T (paper)
mirror: false            # plain DDPG, as in the paper (the quick preset mirrors transitions)
eval_every: 15000        # every 20 episodes
checkpoint_every: 75000
restart_at: 0            # never restart
attempts: 1
eval_target: false       # keep the best online actor only
