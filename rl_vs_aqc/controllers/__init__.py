"""Controllers as tensordict policy modules."""

from rl_vs_aqc.controllers.aqc import AQCPolicy

__all__ = ["AQCPolicy"]
