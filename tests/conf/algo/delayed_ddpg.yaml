# A learner outside the package (tests/plugin_learner.py): on the search path with
# hydra.searchpath=[file://<repo>/tests/conf] and the tests/ directory importable.
_target_: plugin_learner.DelayedDDPGConfig
name: delayed_ddpg
updates_per_frame: null
quick_frames: 80000
quick_restart_at: 24000
history: 0
hidden: 25
residual: null
residual_bound: 10.0
recurrent: 0
search: {}
actor_every: 2
