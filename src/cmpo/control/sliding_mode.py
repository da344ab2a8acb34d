"""The paper's "advanced controller" (Section 7.1, Fig. 9, SPEC §5).

Computed torque with a boundary-layer sliding mode (Slotine-Li), using the nominal model
under model error.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cmpo.envs.dynamics import ArmParams, TwoLinkArm, model_error
from cmpo.envs.presets import BASIC
from cmpo.envs.trajectory import SinusoidTrajectory


def sliding_mode_torque(
    arm: TwoLinkArm,
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    q_des: NDArray[np.float64],
    qd_des: NDArray[np.float64],
    qdd_des: NDArray[np.float64],
    lam: NDArray[np.float64],
    k: NDArray[np.float64],
    phi: float,
) -> NDArray[np.float64]:
    """Slotine-Li sliding-mode torque with a boundary layer (SPEC §5).

    With ``ẽ = q − q_d``: ``s = dẽ/dt + Λẽ``, ``q̇_r = q̇_d − Λẽ``, ``q̈_r = q̈_d − Λ dẽ/dt`` and
    ``τ = M0 q̈_r + C0 q̇_r + G0 − K sat(s/φ)``, where ``arm`` holds the (possibly wrong) model
    ``M0, C0, G0``. The result is unclipped; the plant applies Eq. 12's saturation.
    """
    e = q - q_des
    e_dot = qd - qd_des
    s = e_dot + lam * e
    qd_r = qd_des - lam * e
    qdd_r = qdd_des - lam * e_dot
    m = arm.mass_matrix(q)
    c = arm.coriolis(q, qd)
    return m @ qdd_r + c @ qd_r + arm.gravity(q) - k * np.clip(s / phi, -1.0, 1.0)


@dataclass(frozen=True)
class SlidingModeConfig:
    """Gains of the sliding-mode controller (SPEC §5 defaults).

    Attributes:
        lam: Diagonal of Λ, the sliding surface's slope [1/s].
        k: Diagonal of K, the switching gain [N·m]; above the disturbance bound (2 N·m).
        phi: Boundary-layer width φ.
        model_error: Relative error ε of the controller's model (see
            :func:`cmpo.envs.dynamics.model_error`).
    """

    lam: tuple[float, float] = (10.0, 10.0)
    k: tuple[float, float] = (20.0, 5.0)
    phi: float = 0.1
    model_error: float = 0.0

    def __post_init__(self) -> None:
        """Reject a gain that would not give a sliding mode, naming it."""
        for name in ("lam", "k"):
            value = getattr(self, name)
            if (
                not hasattr(value, "__len__")
                or len(value) != 2
                or not all(_positive_number(v) for v in value)
            ):
                raise ValueError(
                    f"SlidingModeConfig.{name}={value!r}: expected two finite numbers > 0 (one "
                    "per joint)"
                )
        if not _positive_number(self.phi):
            raise ValueError(f"SlidingModeConfig.phi={self.phi!r}: expected a finite number > 0")
        error = self.model_error
        if (
            isinstance(error, bool)
            or not isinstance(error, numbers.Real)
            or not (math.isfinite(error) and error > -1)
        ):
            raise ValueError(
                f"SlidingModeConfig.model_error={error!r}: expected a finite number > -1 "
                "(a relative error of the model's masses and inertias)"
            )


def _positive_number(value: object) -> bool:
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    number = float(value)
    return math.isfinite(number) and number > 0


class SlidingModeController:
    """A torque controller: ``act(obs, t)`` returns the unclipped torque of SPEC §5.

    Its model is ``nominal`` (the ``basic`` arm by default) under model error ε, whatever the
    plant is.
    """

    name = "smc"
    mode = "torque"

    def __init__(
        self,
        config: SlidingModeConfig | None = None,
        trajectory: SinusoidTrajectory | None = None,
        nominal: ArmParams = BASIC,
    ) -> None:
        self.config = config or SlidingModeConfig()  # its gains validated by the config
        self.trajectory = trajectory or SinusoidTrajectory()
        if not isinstance(nominal, ArmParams):
            raise ValueError(
                f"nominal={nominal!r}: expected an ArmParams (e.g. cmpo.envs.presets.arm_params"
                "('basic'))"
            )
        self.nominal = nominal
        self.model = TwoLinkArm(model_error(nominal, self.config.model_error))
        self._lam = np.asarray(self.config.lam, dtype=np.float64)
        self._k = np.asarray(self.config.k, dtype=np.float64)

    def reset(self) -> None:
        """Nothing to reset: the controller has no memory."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.float64]:
        """Torque for observation ``(q, q_d, q̇, q̇_d)`` at time ``t``."""
        o = np.asarray(obs, dtype=np.float64)
        qdd_des = np.array(self.trajectory.acceleration(t))
        return sliding_mode_torque(
            self.model,
            o[0:2],
            o[4:6],
            o[2:4],
            o[6:8],
            qdd_des,
            self._lam,
            self._k,
            self.config.phi,
        )
