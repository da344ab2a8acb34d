"""cmpo: Curiosity Model Policy Optimization for learned PID gain scheduling of a 2-DOF arm.

Importing the package registers ``cmpo/ManipulatorTracking-v0`` with Gymnasium.
"""

from cmpo.envs import register_envs

__version__ = "0.1.0"

register_envs()

__all__ = ["__version__"]
