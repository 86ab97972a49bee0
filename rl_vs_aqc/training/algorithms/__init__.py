"""Learners as modules: each algorithm is one module holding its settings (a dataclass, subclass of
:class:`rl_vs_aqc.config.AlgoConfig`), ``build(cfg, env) -> Agent`` (one member's networks, TorchRL
loss and exploration) and ``Update`` (the update of S ≥ 1 members at once, stacked), and one
``conf/algo/<name>.yaml`` naming its settings class with Hydra's ``_target_``. Nothing lists them:
:func:`rl_vs_aqc.training.loop.learner` finds a learner's module from its settings' class."""
