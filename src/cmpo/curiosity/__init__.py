"""CMPO's curiosity (paper Sections 5.3-5.3.4, Eqs. 16-26; SPEC.md section 7).

``networks`` holds the feature, inverse and forward networks; ``equations`` every equation as a
named pure function; ``learner`` the state that training updates (networks, optimiser, η, ξ).
"""

from cmpo.curiosity.networks import (
    CuriosityConfig,
    CuriosityModule,
    FeatureNetwork,
    InverseModel,
    ResidualForwardModel,
)

__all__ = [
    "CuriosityConfig",
    "CuriosityModule",
    "FeatureNetwork",
    "InverseModel",
    "ResidualForwardModel",
]
