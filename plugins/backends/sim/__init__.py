"""Simulated planar elastic rod: physics (``rod``), the ``sim`` backend, the paper authors'
Fourier/SLSQP model for comparison, and the dataset format written by the ``generate`` task."""

from .backend import LAYOUTS, SimBackend, SimBackendConfig, node_stiffness
from .rod import RodModel, RodSolution, check_reachable, stiffness_profile

__all__ = [
    "LAYOUTS",
    "RodModel",
    "RodSolution",
    "SimBackend",
    "SimBackendConfig",
    "check_reachable",
    "node_stiffness",
    "stiffness_profile",
]
