"""CMPO's curiosity (paper Sections 5.3-5.3.4, Eqs. 16-26; SPEC.md section 7).

``networks`` holds the feature, inverse and forward networks; ``equations`` every equation as a
named pure function; ``learner`` the state that training updates (networks, optimiser, η, ξ).
"""

from cmpo.curiosity.config import CMPOSettings, CuriosityConfig
from cmpo.curiosity.networks import (
    CuriosityModule,
    FeatureNetwork,
    InverseModel,
    ResidualForwardModel,
)

__all__ = [
    "CMPOSettings",
    "CuriosityConfig",
    "CuriosityModule",
    "FeatureNetwork",
    "InverseModel",
    "ResidualForwardModel",
]
