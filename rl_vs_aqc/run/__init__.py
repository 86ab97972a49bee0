"""One run's evaluation and what it writes: :mod:`.evaluate` (grid → records, env path or fused
step), :mod:`.records` (records, summaries, the console table), :mod:`.outputs` (metrics.json,
Parquet, trajectories, TensorBoard) and :mod:`.certify` (the run's certificates, solved with the
mathematics of :mod:`rl_vs_aqc.certificates`)."""
