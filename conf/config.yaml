# rl_vs_aqc: one run = one scenario evaluated on the grid alpha2 × p_bar × t_d × x0 × channel seed.
defaults:
  - _self_
  - plant: paper
  - channel: bernoulli
  - quantizer: paper
  - controller: aqc
  - eval: default
  - train: quick
  - algo: ddpg                  # ddpg | td3 | sac (conf/algo/): the learner of scenario=rl
  - scenario: compare
  - experiment: null            # fig5 | fig6 | table1 (conf/experiment/): a paper figure or table

seed: 0                         # the run's seed: channel streams, x0 draws, exploration
p_bar: 0.0                      # packet-loss bound P(eta=0); a number or a list (a grid axis), in [0, 1)
alpha2: 2.0                     # perturbed plant's alpha (SPEC §1); a number or a list (Table 1 sweeps 1..20)
t_d: [10, 15, 20, 25, 30]       # switch steps (SPEC §5)
x0: [[1.0, -1.0], [-1.5, 0.5], [2.0, 1.0]]   # initial states (the paper's are not given; SPEC §5)
policy: null                    # a trained DDPG policy to load (a cache entry dir or its actor.pt)
policy_cache: outputs/policies  # trained policies, keyed by a hash of their training config
seeds: null                     # every learner's training seeds evaluated (a list; null: the run's seed)
ddpg_seeds: null                # the old name of seeds: still read, with a one-line notice
experiment: null                # set by experiment=...: the report artefacts this run also writes
certify: false                  # true: stability certificates in metrics.json (rl_vs_aqc/run/certify.py)
sb3_trusted: false              # true: policy=sb3:PATH loads with SB3's own load, which unpickles (runs) the file
device: cpu                     # cpu | cuda | cuda:<index> | auto: the env path, the networks, the buffer, the update

hydra:
  job:
    chdir: false
  run:
    dir: outputs/runs/${run_name:${scenario.name},${p_bar},${seed}}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${run_name:${scenario.name},${p_bar},${seed}}
