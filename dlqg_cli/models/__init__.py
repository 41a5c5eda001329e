"""Plant models: the protocol, the built-in models and the loader for user models."""

from .base import LinearOutput, Model, PlantModel, check_model, complex_step_jacobian
from .lti import LTI
from .two_link import TwoLink, TwoLinkParams

__all__ = [
    "Model",
    "PlantModel",
    "LinearOutput",
    "LTI",
    "TwoLink",
    "TwoLinkParams",
    "check_model",
    "complex_step_jacobian",
]
