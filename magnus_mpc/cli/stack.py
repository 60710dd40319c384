"""Compose a controller stack for a scenario: the one place controllers meet the world.

``build_stack("mpc", "ukf", scenario)`` returns the controller, the estimator
(``None`` = perfect state) and the initial state the run should start from.
The MPC's reference is the tracking reference for the scenario's *mean*
wind profile (``magnus_mpc.control.reference_cache``), optimized once and
cached (optionally with a family of references for that profile scaled by
``REFERENCE_FAMILY_SCALES``, which the MPC switches between at cycle wraps as
its estimate of the mean wind drifts); the controller never sees the
turbulence realization. Every controller is wrapped in the operating-envelope
supervisor (``magnus_mpc.control.supervisor``) unless ``envelope=None``. The UKF's
settings default to ``site_ukf_config(scenario)`` (sized by the site's turbulence).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.control.supervisor import EnvelopeConfig, EnvelopeSupervisor
from magnus_mpc.control.tracking import reverses_spin
from magnus_mpc.model import Model
from magnus_mpc.params import (
    Limits,
    SystemParams,
    argument_type_error,
    check_instance,
    check_range,
)
from magnus_mpc.site import WindProfile

if TYPE_CHECKING:
    from magnus_mpc.estimation.ukf import UKFConfig

__all__ = ["CONTROLLERS", "ESTIMATORS", "Stack", "build_stack", "site_ukf_config"]

CONTROLLERS: tuple[str, ...] = ("mpc", "baseline", "baseline-nospin")
ESTIMATORS: tuple[str, ...] = ("ukf", "truth")
#: Wind scales of the MPC's alternative references (the main one is 1). Off by default:
#: on turbulent-10 (400 s, seeds 0-4) switching on the past minute's mean wind lost 3-4 %
#: on the seeds where it switched (the turbulence's slow part does not persist over a
#: ~90 s cycle); it pays where the mean wind itself shifts (see ``MPCController``).
REFERENCE_FAMILY_SCALES: tuple[float, ...] = (0.8, 0.9, 1.1, 1.2)
#: Fraction of the cylinder drive's acceleration a spin-reversing reference may use (see
#: ``_drive_feasible_reference``; at 0.9 the MPC sank to 31.9 m at 6 m/s, at 0.8 to 33.9 m).
REFERENCE_SPIN_RATE_FRACTION = 0.8
#: Altitude margin of a light-wind reference (``_drive_feasible_reference``), m, and its
#: growth per m/s of the site's turbulence ``sigma_u`` (m per m/s).
LIGHT_WIND_ALTITUDE_MARGIN_M = 12.0
LIGHT_WIND_ALTITUDE_MARGIN_PER_SIGMA = 10.0
#: The operating envelope every stack flies in unless told otherwise (frozen).
DEFAULT_ENVELOPE = EnvelopeConfig()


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
    nominal_reference
        The reference the stack builds by default (``ReferenceBackoff``'s margins) where a
        rope-speed margin was given (``build_stack(reference_speed_margin=...)``; at the
        default's margin ``reference`` itself), else ``None``: the power to judge a run
        against, since a reference further inside the limits harvests less itself.
    """

    controller: Any
    estimator: Any
    x0: np.ndarray
    reference: Any = None
    nominal_reference: Any = None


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

    An automatic drum damper (``drum_damping = None``, the default) is switched off on a
    plant without the drum-rope mode it damps (no elastic rope or no drum inertia: the
    drum's speed is the rope's); a value given is kept. There it only fed the estimate's error
    back into the winch: on turbulent-10 with the bare model plant and the UKF the loop
    oscillated, the rope force reaching 61.0 kN in 30 s (49.4 kN without the damper).
    """
    cfg = config if config is not None else MPCConfig()
    plant = getattr(scenario, "plant", None)
    if plant is None:
        return cfg
    if not cfg.has_spin_drive and getattr(plant, "spin_drive", False):
        cfg = replace(cfg, spin_drive_tau_s=float(plant.spin.tau_s),
                      spin_drive_accel_max=float(plant.spin.accel_max_rad_s2))
    if cfg.drum_damping is None and not (getattr(plant, "rope_elasticity", True)
                                         and getattr(plant, "drum_inertia", True)):
        cfg = replace(cfg, drum_damping=0.0)
    return cfg


def site_ukf_config(scenario: Any = None, base: UKFConfig | None = None) -> UKFConfig:
    """The UKF settings ``build_stack`` gives a scenario's site when none are given.

    ``base`` (default ``UKFConfig()``) with the wind prior and the anemometer noise sized by
    the site's turbulence. To change one field and keep the site's sizing, start from it:
    ``replace(site_ukf_config(scenario), accel_psd_m2_s3=0.3)`` (``dataclasses.replace``)
    and pass that as ``build_stack(..., ukf_config=...)``, which uses it as given.

    Parameters
    ----------
    scenario
        A ``sim.scenarios.Scenario``; ``None`` (no site turbulence) returns ``base``.
    base
        The settings to widen (default ``UKFConfig()``).

    Returns
    -------
    UKFConfig
        The filter's Gauss-Markov wind has a stationary spread ``wind_std_m_s`` (default
        1 m/s: turbulent-10's ``sigma_u``). A site more turbulent than ``base``'s spread
        (the scenario's turbulence intensity times its hub-height mean speed, m/s: a
        site-assessment figure, not the realized wind) gets ``wind_std_m_s = sigma_u``,
        and the ground anemometer's noise as a reading of the ABM's wind
        (``anemometer_std_m_s``, 1.2 m/s at 1 m/s) scaled by the same factor: the gusts
        that reach the ABM and not the 10 m mast grow with ``sigma_u`` (turbulent-18:
        2.286 and 2.743 m/s). A calmer site keeps ``base`` (a prior narrower than the
        gusts and events a site without a turbulence figure may still see would make the
        filter slow to follow them).

    Notes
    -----
    Measured, the prior (MPC + UKF, full plant, 600 s, seeds 0-3, 10 m/s at intensity
    0.20, i.e. sigma_u = 2 m/s): rejected samples 1007 / 1506 / 709 / 1139 -> 841 / 1218 /
    526 / 686, energy over the run 34.6 / 33.3 / 41.1 / 32.4 -> 35.3 / 33.9 / 41.0 /
    38.5 MJ (+5 %); turbulent-18 (2.29 m/s), seeds 0-1: 44.7 / 42.5 -> 44.6 / 44.2 MJ,
    rejections 1640 / 1473 -> 1063 / 1031.
    The anemometer's scaling, over the 130 runs of the 200-run campaign it changes (sites
    with sigma_u over 1 m/s): energy +6.3 % (95 runs gain, the largest loss 5.6 kW of a
    run's mean power), estimator resets 10038 -> 2286, the wind's RMS error at intensity
    0.20 2.12 -> 1.21 m/s on average (at 16 m/s, 3.0-3.7 -> 1.2-1.4 m/s: at the
    turbulent-10 noise the filter followed the mast's wind, not the ABM's); mean power at
    intensity 0.20 66.9 / 66.0 / 65.8 / 74.4 / 59.3 -> 71.0 / 71.2 / 79.0 / 88.0 /
    78.0 kW at 8-16 m/s; no run below the 32 m altitude (one at 30.6 m before).
    """
    from magnus_mpc.estimation.ukf import UKFConfig

    cfg = UKFConfig() if base is None else base
    sigma_u = _site_sigma_u(scenario)
    if sigma_u > cfg.wind_std_m_s:
        cfg = replace(cfg, wind_std_m_s=sigma_u,
                      anemometer_std_m_s=cfg.anemometer_std_m_s * sigma_u / cfg.wind_std_m_s)
    return cfg


def _site_sigma_u(scenario: Any) -> float:
    """The site's turbulence ``sigma_u`` (m/s) from the scenario's description, 0 without."""
    turb = getattr(getattr(scenario, "wind", None), "turbulence", None)
    if turb is None or not turb.intensity > 0.0:
        return 0.0
    return float(turb.sigma_u_m_s(scenario.wind.profile))


def light_wind_altitude_margin(sigma_u: float) -> float:
    """Altitude margin (m, whole metres) of a light-wind reference at a site whose
    turbulence is ``sigma_u`` (m/s): ``LIGHT_WIND_ALTITUDE_MARGIN_M`` plus
    ``LIGHT_WIND_ALTITUDE_MARGIN_PER_SIGMA`` per m/s."""
    return float(round(LIGHT_WIND_ALTITUDE_MARGIN_M
                       + LIGHT_WIND_ALTITUDE_MARGIN_PER_SIGMA * max(sigma_u, 0.0)))


def _drive_feasible_reference(params: SystemParams, limits: Limits, profile: WindProfile,
                              config: MPCConfig, progress: Callable[[str], None] | None,
                              sigma_u: float = 0.0, backoff: Any = None) -> Any:
    """The tracking reference for ``profile``, re-optimized within the cylinder drive's
    reach when the free optimum reverses the spin.

    Below about 10 m/s the optimal cycle dives with negative lift and reverses the spin at
    the bottom (4, 6 and 8 m/s: from -20 to -28 rad/s up to +18 to +28 rad/s); a drive of
    5 rad/s^2 needs ~10 s for that, and the MPC, whose plan does reverse it, sank to 16.9 /
    13.0 m at 4 / 6 m/s (limit 32 m; calm, perfect state, 600 s). Such a cycle is
    re-optimized with the spin acceleration bounded at ``REFERENCE_SPIN_RATE_FRACTION`` of
    the drive's, the winch-force rate at the MPC's ``F_rate_max`` and an altitude margin
    (``light_wind_altitude_margin``) of 12 m in calm air (measured: 39.1 / 33.9 / 39.7 m at
    4 / 6 / 8 m/s, 17.25 / 48.1 / 77.8 kW against 15.7 / 47.2 / 79.9 kW) growing by 10 m
    per m/s of the site's ``sigma_u``: the cycle dives at up to 20 m/s and pulls out at the
    drive's 5 rad/s^2, so a lull or a timing error of a fraction of a second costs metres.
    Measured at 8 m/s (UKF, 600 s, seeds 0-3 of the 200-run campaign's cells): at TI 0.10
    the 12 m cycle took the ABM to 26.9-32.2 m, a 20 m one to 35.7-37.3 m (77.7 against
    76.9 kW); at TI 0.20 12 / 20 / 28 m gave 20.6-26.4 / 28.8-36.3 / 39.8-46.0 m (69.3 /
    68.7 / 68.9 kW); in calm air (perfect state) a 28 m margin cost nothing at 8 m/s
    (77.9 against 77.8 kW) but 0.4 / 1.0 kW at 4 / 6 m/s, hence the scaling. Cycles that
    keep their spin positive (10 m/s and up) are left as they are: the same back-off (with
    the spin rate at 4 rad/s^2) lowered calm tracking at 10 m/s from 99.6 % to 90.9 % of
    the reference. ``backoff`` (a ``ReferenceBackoff``; ``None``: the default) is the
    base of both.
    """
    from magnus_mpc.control.reference_cache import ReferenceBackoff, tracking_reference

    base = ReferenceBackoff() if backoff is None else backoff
    cycle = tracking_reference(params, limits, profile, backoff=base, progress=progress)
    if not config.has_spin_drive or not reverses_spin(np.asarray(cycle.u)[:, 1]):
        return cycle
    bo = replace(base, z=light_wind_altitude_margin(sigma_u),
                 F_rate_max=config.F_rate_max,
                 spin_rate_max=REFERENCE_SPIN_RATE_FRACTION * config.spin_drive_accel_max)
    if progress is not None:
        progress(f"the {profile.speed_m_s:g} m/s cycle reverses the spin: re-optimizing it "
                 f"within the spin drive's reach ({bo.spin_rate_max:g} rad/s^2, altitude "
                 f"margin {bo.z:g} m)")
    return tracking_reference(params, limits, profile, backoff=bo, progress=progress)


def _check_argument_types(scenario: Any, params: Any, limits: Any, mpc_config: Any,
                          ukf_config: Any, envelope: Any, wind: Any) -> None:
    """``TypeError`` naming the first ``build_stack`` argument of the wrong kind."""
    if scenario is not None and not (hasattr(scenario, "wind") and hasattr(scenario, "x0")):
        hint = ""
        if isinstance(scenario, str):  # the stack does not import the world: no look-up
            hint = f"look a name up with sim.scenarios.load_scenario({scenario!r})"
        elif hasattr(scenario, "scenario"):
            hint = "give the Scenario a World is built from (world.scenario)"
        raise argument_type_error("build_stack", "scenario", scenario,
                                  "a sim.scenarios.Scenario (or None)", hint)
    for name, value, cls in (("params", params, SystemParams), ("limits", limits, Limits),
                             ("mpc_config", mpc_config, MPCConfig),
                             ("envelope", envelope, EnvelopeConfig),
                             ("wind", wind, WindProfile)):
        check_instance("build_stack", name, value, cls)
    if ukf_config is not None:
        from magnus_mpc.estimation.ukf import UKFConfig

        check_instance("build_stack", "ukf_config", ukf_config, UKFConfig)


def build_stack(
    controller: str,
    estimator: str,
    scenario: Any = None,
    *,
    params: SystemParams | None = None,
    limits: Limits | None = None,
    cycle: Any = None,
    mpc_config: MPCConfig | None = None,
    ukf_config: UKFConfig | None = None,
    progress: Callable[[str], None] | None = None,
    reference_family: bool = False,
    envelope: EnvelopeConfig | None = DEFAULT_ENVELOPE,
    reference_speed_margin: float | None = None,
    wind: WindProfile | None = None,
) -> Stack:
    """Build ``controller`` (see ``CONTROLLERS``) with ``estimator`` (see ``ESTIMATORS``).

    Parameters
    ----------
    scenario
        A ``sim.scenarios.Scenario`` (its mean wind profile shapes the reference), or
        ``None`` for the study's 10 m/s uniform wind.
    cycle
        A reference ``Cycle`` to track instead of the cached tracking reference; only
        with the ``mpc`` controller (a ``ValueError`` otherwise).
    reference_family
        Give the MPC the family of references over mean wind (``REFERENCE_FAMILY_SCALES``)
        besides the main one; only with the ``mpc`` controller and without ``cycle`` (a
        ``ValueError`` otherwise).
    reference_speed_margin
        How far inside the rope-speed limits the tracking reference is optimized, m/s, in
        [0, 2] (``None``: ``ReferenceBackoff.v_r``, 0.1 m/s); only with the ``mpc``
        controller and without ``cycle``. Measured on
        turbulent-10 (UKF, full plant, 600 s, seeds 0-4; README.md): 0.4 held every limit
        (drum within [-6.07, 4.46] m/s, rope force <= 50.2 kN) at 92.1 % of its own
        reference's power and 86.7 % of the default reference's; the default 0.1
        harvests 2.5 kW more per seed and breaks the drum-speed and rope-force limits on
        one of the five seeds. With ``MPCConfig(linearize_along="prediction")``, 0.3 gave
        90.2 % of the default reference's power over those seeds with every limit held
        (README.md); ``Stack.nominal_reference`` is then the default reference.
    mpc_config
        MPC settings (defaults when ``None``). The MPC's cylinder-drive model is taken
        from the scenario's plant unless ``mpc_config`` sets one (see ``_with_actuators``).
    ukf_config
        UKF settings. ``None``: ``site_ukf_config(scenario)``, the defaults with the wind
        prior and the anemometer noise widened to the site's turbulence. Given, they are
        used exactly as given (not widened): to change one field and keep the site's
        widening, pass ``dataclasses.replace(site_ukf_config(scenario), field=value)``.
        ``magnus-mpc simulate --config`` uses its ``[ukf]`` table the same way.
    envelope
        The operating envelope: the controller is wrapped in an ``EnvelopeSupervisor``
        that reels the machine in safely beyond it; ``None`` flies the bare controller.
    wind
        The site's mean wind profile without a scenario (default the study's 10 m/s
        uniform wind): the MPC's reference is optimized for it. Not with ``scenario``,
        whose own profile is used.

    Raises
    ------
    TypeError
        An argument of the wrong kind (a scenario's name instead of the ``Scenario``, a
        mapping instead of a settings object), named with what was given.
    ValueError
        An unknown controller or estimator, or arguments that do not go together.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r} is not one of {', '.join(CONTROLLERS)}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator {estimator!r} is not one of {', '.join(ESTIMATORS)}")
    _check_argument_types(scenario, params, limits, mpc_config, ukf_config, envelope, wind)
    model = Model(params)
    limits = limits if limits is not None else Limits()
    if wind is not None and scenario is not None:
        raise ValueError("build_stack: give the wind profile through the scenario or "
                         "through wind, not both")
    profile = _profile_of(scenario) if wind is None else wind
    x0 = np.asarray(scenario.x0 if scenario is not None else (40.0, 40.0, 0.0, 0.0), float)
    reference = nominal = None
    backoff = None
    if cycle is not None and controller != "mpc":
        raise ValueError(f"build_stack: cycle needs the mpc controller (the {controller} "
                         "rule tracks no cycle)")
    if reference_family and (controller != "mpc" or cycle is not None):
        raise ValueError("build_stack: reference_family needs the mpc controller and no "
                         "cycle (the family is optimized for the mean wind, as the cached "
                         "reference is; a given cycle has none)")
    if reference_speed_margin is not None:
        if controller != "mpc" or cycle is not None:
            raise ValueError("build_stack: reference_speed_margin needs the mpc controller and "
                             "no cycle")
        from magnus_mpc.control.reference_cache import V_R_MARGIN_MAX_M_S, ReferenceBackoff

        check_range("build_stack", "reference_speed_margin", reference_speed_margin, 0.0,
                    V_R_MARGIN_MAX_M_S)
        backoff = ReferenceBackoff(v_r=reference_speed_margin)
        if backoff == ReferenceBackoff():  # the default's margin: the default reference
            backoff = None
    if controller == "mpc":
        family: list[tuple[float, Any]] = []
        cfg = _with_actuators(mpc_config, scenario)
        if cycle is None:
            sigma_u = _site_sigma_u(scenario)
            cycle = _drive_feasible_reference(model.params, limits, profile, cfg, progress,
                                              sigma_u, backoff)
            if reference_family:
                family = [(k, _drive_feasible_reference(
                    model.params, limits, replace(profile, speed_m_s=k * profile.speed_m_s),
                    cfg, progress, sigma_u, backoff))
                    for k in REFERENCE_FAMILY_SCALES]
        reference = cycle
        if backoff is not None:  # another margin: the default reference to judge by
            nominal = _drive_feasible_reference(model.params, limits, profile, cfg, progress,
                                                sigma_u, None)
        elif reference_speed_margin is not None:  # the default's margin, given: itself
            nominal = cycle
        ctrl: Any = MPCController(cycle, model, limits, cfg, wind_profile=profile,
                                  family=family)
        x0 = np.asarray(cycle.at(0.0)[0], float).ravel()  # start on the reference
    elif controller == "baseline":
        ctrl = BaselineController(model, limits)
    else:  # the study's rule without spin while descending: a better-tuned heuristic
        from magnus_mpc.control.baseline import BaselineConfig

        ctrl = BaselineController(model, limits, BaselineConfig(K_cyl=0.0))
    if envelope is not None:
        if reference is not None and envelope.l_resume_m is None:  # resume next to the cycle
            xs = np.asarray(reference.x, float)
            k = int(np.argmin(np.hypot(xs[:, 0], xs[:, 1])))
            elev = envelope.resume_elevation_deg
            envelope = replace(envelope, l_resume_m=float(np.hypot(xs[k, 0], xs[k, 1])),
                               resume_elevation_deg=elev if elev is not None else float(
                                   np.degrees(np.arctan2(xs[k, 1], xs[k, 0]))))
        drive = _with_actuators(MPCConfig(), scenario)  # the scenario's cylinder drive
        if envelope.spin_accel_rad_s2 is None and drive.has_spin_drive:
            envelope = replace(envelope, spin_accel_rad_s2=drive.spin_drive_accel_max)
        ctrl = EnvelopeSupervisor(ctrl, model, limits, envelope)
    est = None
    if estimator == "ukf":
        from magnus_mpc.estimation.ukf import UnscentedKalmanEstimator

        cfg_ukf = site_ukf_config(scenario) if ukf_config is None else ukf_config
        est = UnscentedKalmanEstimator(model, cfg_ukf, profile=profile)
    return Stack(ctrl, est, x0, reference, nominal)
