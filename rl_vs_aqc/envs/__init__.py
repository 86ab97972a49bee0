"""TorchRL shells around the math core: the batched quantized plant and its transforms."""

from rl_vs_aqc.envs.quantized_plant import QuantizedPlantEnv
from rl_vs_aqc.envs.transforms import DynamicsSwitch, PacketLoss

__all__ = ["QuantizedPlantEnv", "PacketLoss", "DynamicsSwitch"]
