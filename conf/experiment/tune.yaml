# @package _global_
# python train.py -m experiment=tune algo=td3 (issue #25): Optuna's TPE tunes the learner's recipe,
# each trial 3 training seeds trained as one ensemble on alpha2_loss (the learners experiment's
# randomized distribution) and scored by P(✓) averaged over a validation grid disjoint from every
# test grid (Table 1's and the learners experiment's: other α2, t_d, x0 and channel streams;
# checked before a trial runs, rl_vs_aqc/report/tune.py). Each trial writes tune.json; the study
# lives in the sweep dir's optuna.db, so a rerun continues it (hydra.sweeper.n_trials more trials);
# `python -m rl_vs_aqc.report.tune outputs/tune/td3` writes the best recipe as conf/algo/td3_tuned.yaml.
defaults:
  - override /hydra/sweeper: optuna
  - override /scenario: rl

experiment: tune
seed: 1                         # the validation channel streams: stream_keys(1, ·), the tests' are seed 0's
seeds: [0, 1, 2]                # each trial's training seeds, one ensemble
alpha2: [1.5, 2.5, 3.5, 4.5]    # the validation grid (Table 1's α2 are the integers 1..20)
p_bar: [0.0, 0.15, 0.3]
t_d: [12, 18, 24, 28]           # (the tests': 10, 15, 20, 25, 30)
x0: [[0.5, -1.5], [-1.0, 1.0], [1.5, 1.5]]   # (the tests': [1, −1], [−1.5, 0.5], [2, 1])
train:
  ensemble: true
  alpha2: [1, 5]                # alpha2_loss: α2 ~ U[1, 5] at t_d ~ U{10..30}, p̄ ~ U[0, 0.3]
  p_bar: [0, 0.3]
eval:
  n_seeds: 5                    # channel streams per p̄ > 0
  trajectories: false
  tb_traces: 0

hydra:
  sweep:
    dir: outputs/tune/${algo.name}
    subdir: trial_${now:%Y%m%d-%H%M%S}_${hydra.job.num}   # a resumed sweep's trials beside the first ones'
  sweeper:
    sampler:                    # TPE seeded 0 + the trials the study holds: reproducible, and a
      seed: ${study_seed:${hydra.sweeper.storage},${hydra.sweeper.study_name},0}   # rerun draws anew
    direction: maximize
    study_name: tune_${algo.name}
    storage: ${sqlite_storage:${hydra.sweep.dir},optuna.db}
    n_trials: 40
    n_jobs: 1
    # the learner's own keys (its conf/algo/<name>.yaml `search:`, its exploration) beside these
    custom_search_space: rl_vs_aqc.report.tune.learner_search_space
    params:
      train.lr_actor: tag(log, interval(1e-5, 1e-3))
      train.lr_critic: tag(log, interval(1e-4, 1e-2))
      train.tau: tag(log, interval(1e-4, 3e-2))
      train.gamma: interval(0.8, 0.99)
      train.batch_size: choice(64, 128, 256, 512)
      algo.updates_per_frame: choice(0.25, 0.5, 1.0)
      algo.hidden: choice(16, 25, 50, 100)
