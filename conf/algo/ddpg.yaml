# DDPG, the paper's learner (Alg. 2): OU exploration and the update settings of the `train` group.
defaults:
  - ddpg_schema
  - _self_

name: ddpg
updates_per_frame: null    # null: train.updates_per_frame
