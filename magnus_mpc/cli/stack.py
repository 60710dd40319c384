"""Compose a controller stack for a scenario: the one place controllers meet the world.

``build_stack("mpc", "ukf", scenario)`` returns the controller, the estimator
(``None`` = perfect state) and the initial state the run should start from.
The MPC's reference is the tracking reference for the scenario's *mean*
wind profile (``magnus_mpc.control.reference_cache``), optimized once and
cached (optionally with a family of references for that profile scaled by
``REFERENCE_FAMILY_SCALES``, which the MPC switches between at cycle wraps as
its estimate of the mean wind drifts); the controller never sees the
turbulence realization.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.model import Model
from magnus_mpc.params import Limits, SystemParams
from magnus_mpc.site import WindProfile

__all__ = ["CONTROLLERS", "ESTIMATORS", "Stack", "build_stack"]

CONTROLLERS: tuple[str, ...] = ("mpc", "baseline", "baseline-nospin")
ESTIMATORS: tuple[str, ...] = ("ukf", "truth")
#: Wind scales of the MPC's alternative references (the main one is 1). Off by default:
#: on turbulent-10 (400 s, seeds 0-4) switching on the past minute's mean wind lost 3-4 %
#: on the seeds where it switched (the turbulence's slow part does not persist over a
#: ~90 s cycle); it pays where the mean wind itself shifts (see ``MPCController``).
REFERENCE_FAMILY_SCALES: tuple[float, ...] = (0.8, 0.9, 1.1, 1.2)


@dataclass
class Stack:
    """A composed stack.

    Attributes
    ----------
    controller
        The controller (``Controller`` protocol).
    estimator
        The estimator, or ``None`` for perfect state.
    x0 : numpy.ndarray
        Initial state for the run (m, m, m/s, m/s).
    reference
        The MPC's reference ``Cycle`` (``None`` for the heuristics).
    """

    controller: Any
    estimator: Any
    x0: np.ndarray
    reference: Any = None


def _profile_of(scenario: Any) -> WindProfile:
    if scenario is None:
        return WindProfile()
    return scenario.wind.profile


def _with_actuators(config: MPCConfig | None, scenario: Any) -> MPCConfig:
    """The MPC settings with the scenario's cylinder drive filled in.

    The drive's time constant and acceleration limit are actuator data (a datasheet's),
    read from the scenario's plant description (``plant.spin_drive``, ``plant.spin.tau_s``,
    ``plant.spin.accel_max_rad_s2``) when the settings model no drive of their own
    (``spin_drive_tau_s = 0``). The controller never sees the plant's state.
    """
    cfg = config if config is not None else MPCConfig()
    plant = getattr(scenario, "plant", None)
    if plant is None:
        return cfg
    if not cfg.has_spin_drive and getattr(plant, "spin_drive", False):
        cfg = replace(cfg, spin_drive_tau_s=float(plant.spin.tau_s),
                      spin_drive_accel_max=float(plant.spin.accel_max_rad_s2))
    return cfg


def build_stack(
    controller: str,
    estimator: str,
    scenario: Any = None,
    *,
    params: SystemParams | None = None,
    limits: Limits | None = None,
    cycle: Any = None,
    mpc_config: MPCConfig | None = None,
    ukf_config: Any = None,
    progress: Callable[[str], None] | None = None,
    reference_family: bool = False,
) -> Stack:
    """Build ``controller`` (see ``CONTROLLERS``) with ``estimator`` (see ``ESTIMATORS``).

    Parameters
    ----------
    scenario
        A ``sim.scenarios.Scenario`` (its mean wind profile shapes the reference), or
        ``None`` for the study's 10 m/s uniform wind.
    cycle
        A reference ``Cycle`` to track instead of the cached tracking reference.
    reference_family
        Give the MPC the family of references over mean wind (``REFERENCE_FAMILY_SCALES``)
        besides the main one; only without ``cycle``.
    mpc_config, ukf_config
        Settings (defaults when ``None``). The MPC's cylinder-drive model is taken from
        the scenario's plant unless ``mpc_config`` sets one (see ``_with_actuators``).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r} is not one of {', '.join(CONTROLLERS)}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {', '.join(ESTIMATORS)}")
    model = Model(params)
    limits = limits if limits is not None else Limits()
    profile = _profile_of(scenario)
    x0 = np.asarray(scenario.x0 if scenario is not None else (40.0, 40.0, 0.0, 0.0), float)
    reference = None
    if controller == "mpc":
        family: list[tuple[float, Any]] = []
        if cycle is None:
            from magnus_mpc.control.reference_cache import tracking_reference

            cycle = tracking_reference(model.params, limits, profile, progress=progress)
            if reference_family:
                family = [(k, tracking_reference(
                    model.params, limits, replace(profile, speed_m_s=k * profile.speed_m_s),
                    progress=progress)) for k in REFERENCE_FAMILY_SCALES]
        reference = cycle
        ctrl: Any = MPCController(cycle, model, limits, _with_actuators(mpc_config, scenario),
                                  wind_profile=profile, family=family)
        x0 = np.asarray(cycle.at(0.0)[0], float).ravel()  # start on the reference
    elif controller == "baseline":
        ctrl = BaselineController(model, limits)
    else:  # the study's rule without spin while descending: a better-tuned heuristic
        from magnus_mpc.control.baseline import BaselineConfig

        ctrl = BaselineController(model, limits, BaselineConfig(K_cyl=0.0))
    est = None
    if estimator == "ukf":
        from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator

        est = UnscentedKalmanEstimator(model, ukf_config if ukf_config is not None
                                       else UKFConfig(), profile=profile)
    return Stack(ctrl, est, x0, reference)
