"""PyTorch side of tinynav: the three learned heads, the B-spline residual parameterisation, the
DDPM schedule, and export to the safetensors + JSON layout the Rust runtime loads."""

from .bspline import basis_matrix, straight_line_control_points, decode_residual
from .ddpm import DdpmSchedule
from .modules import EgressHead, NavPredictor, Generator, HeadsConfig, TinyNavHeads, count_parameters

__all__ = [
    "basis_matrix", "straight_line_control_points", "decode_residual", "DdpmSchedule",
    "EgressHead", "NavPredictor", "Generator", "HeadsConfig", "TinyNavHeads", "count_parameters",
]
