defaults:
  - schema
  - _self_

horizon: 300         # steps per rollout (SPEC §5)
n_seeds: 1           # Monte Carlo channel seeds per grid cell
tol: 0.1             # stable: max |x| <= tol over the last tail_fraction of the horizon (SPEC §6)
x_div: 1.0e6         # and max |x| < x_div
tail_fraction: 0.1
tb_traces: 6         # rollouts per controller traced step by step in TensorBoard
trajectories: auto   # save trajectories.pt with every rollout: true, false (record only what the metrics
                     # need) or auto (true for runs of at most 10,000 rollouts, said on the console)
chunk: 32768         # plants rolled out at once; peak memory is bounded by it, records do not depend on it
                     # (0: the whole grid at once)
shard: null          # [i, n]: only the i-th of n disjoint, balanced parts of the grid (a cluster sweep)
fused: auto          # AQC and AC through the compiled fused step (rl_vs_aqc/evaluation/fused.py), the same
                     # records as the TorchRL env path: true, false, or auto (from 20,000 rollouts of a
                     # controller when trajectories are not kept)
