"""rl_vs_aqc: DDPG against the Adaptive Quantized Controller on a quantized, lossy, switching plant.

The math core (:mod:`plant`, :mod:`quantizer`, :mod:`design`, :mod:`verdicts`,
:mod:`random_streams`) is plain batched-tensor functions; ``envs``, ``controllers`` and
``evaluation`` are thin TorchRL shells around it; :mod:`rl_vs_aqc.pipeline` composes a run.
"""

__version__ = "0.1.0"


def evaluate(overrides=(), policy=None, name="policy", controllers=("aqc",)):
    """Records of a grid for a notebook user: see :func:`rl_vs_aqc.api.evaluate`."""
    from rl_vs_aqc.api import evaluate as _evaluate

    return _evaluate(overrides, policy=policy, name=name, controllers=controllers)


def read_sweep(multirun_dir, records=False, partial=False):
    """A Hydra multirun as a pandas DataFrame: see :func:`rl_vs_aqc.aggregate.read_sweep`."""
    from rl_vs_aqc.aggregate import read_sweep as _read_sweep

    return _read_sweep(multirun_dir, records=records, partial=partial)
