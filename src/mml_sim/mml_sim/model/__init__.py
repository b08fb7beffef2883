"""The physics core: parameters, the chain model, integration, analysis (no rclpy)."""
from .params import SwimmerParams, preset, PRESETS, load_params
from .chain import ChainModel
from .literal import LiteralEq10
from .integrate import integrate, Stepper, Solution, SolverError

__all__ = ["SwimmerParams", "preset", "PRESETS", "load_params", "ChainModel",
           "LiteralEq10", "integrate", "Stepper", "Solution", "SolverError"]
