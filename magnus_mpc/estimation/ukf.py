"""Unscented Kalman filter for the ABM's state and the wind at the ABM.

State ``X = [x, z, vx, vz, v_wx, v_wz]`` (m, m, m/s, m/s, m/s, m/s).

Process model
    Position and velocity: the controller's model (``magnus_mpc.model``, smooth
    spin sign) discretized with ``magnus_mpc.integrators.rk4_function``, wind
    held over each RK4 step. Wind: a first-order Gauss--Markov process around a
    mean wind ``w_mean``, ``w_{k+1} = w_mean + exp(-dt/T) (w_k - w_mean)``; the
    mean itself drifts slowly (an exponential average of the estimated wind with
    time constant ``mean_wind_tau_s``, kept at the profile's reference height and
    scaled to the ABM's altitude by the site's mean profile, so it follows shear).
    All ``2n+1`` sigma points go through one compiled call (``PackedFunction`` of
    the map of the transition), instead of filterpy's per-point Python loop.

Inputs
    ``u = [F_rw, w_cyl]``. With ``input_source = "measured"`` the filter uses the
    load cell (winch rope tension) and the tachometer (spin) when a sample no
    older than ``input_max_age_s`` exists, the commanded value otherwise. The
    actuators lag the command in the full plant (winch drive bandwidth, drum
    inertia, spin drive), so the measured values are closer to what acted on
    the ABM; their noise enters the process noise. Measured on ``turbulent-10``
    over 200 s: wind RMSE 0.25 m/s with the measured values, 0.36 m/s with the
    command. A negative commanded force is clipped to zero (a rope cannot push).

Measurements (multirate, any subset per step, none is normal)
    ``gnss_pos`` [x, z], ``gnss_vel`` [vx, vz], ``winch_length`` (straight-line
    rope length over ``1 + F/EA``, m; off by default), ``winch_speed`` (radial
    speed, m/s; off by default), ``anemometer`` (wind at 10 m; the ABM's wind
    scaled by the mean profile's ratio ``speed(10 m) / speed(z)``). All samples
    that arrived in a step form one joint update (filterpy's ``update`` with the
    measurement sigma points evaluated in one vectorized call).

Latency
    A sample stamped ``t_m`` arriving at ``t > t_m`` is compared with the state
    propagated *backwards* over ``tau = t - t_m`` (``latency_model = "rk4"``:
    through the same RK4 under the current input, wind held,
    ``h(X) = h_0(rk4(X, u, w, p, -tau))``; ``"kinematic"``: ``p - tau v``, velocity
    kept; the default, because the model's accelerations are off in the full
    plant). This is evaluated on all sigma points, so the cross-covariance is
    consistent. The approximation: the process noise over ``tau`` and the input's
    change over ``tau`` are neglected (``tau`` is 50-60 ms for the default GNSS).
    Samples older than ``max_latency_s`` are rejected as ``stale``, samples
    stamped after the step as ``future`` (both counted).

Robustness
    Each sample is gated on its own Mahalanobis distance (chi-square quantile
    ``gate_probability`` with the channel's dimension); rejections and
    non-finite samples are counted per channel. After ``reset_after_rejections``
    consecutive rejections of one channel, the covariance is re-initialized and
    that sample is applied ungated (counted as a reset); before that, each step
    with a rejection multiplies the covariance by ``rejection_inflation``. A
    channel repeating bit-identical values ``stuck_after`` times is ``stuck``.
    The covariance is symmetrized and its eigenvalues clipped to
    ``[cov_floor, cov_ceiling]`` after every predict and update; a covariance
    that cannot be factored is re-conditioned (``cov_repairs``); a prediction
    that turns non-finite is undone (``predict_failures``), a sigma point the
    model cannot propagate moves kinematically (``sigma_fallbacks``); a state beyond
    10 km or 100 m/s returns to the last sane one (``divergences``). None of these
    raise: bad data and numerical trouble are counted in ``counts`` and
    ``Estimate.extra``.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman import unscented_transform as _unscented_transform
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.stats import chi2

from magnus_mpc.estimation.base import Estimate
from magnus_mpc.integrators import rk4_function
from magnus_mpc.measurements import (
    ANEMOMETER,
    GNSS_POS,
    GNSS_VEL,
    LOAD_CELL,
    TACHOMETER,
    WINCH_LENGTH,
    WINCH_SPEED,
    Measurement,
)
from magnus_mpc.model import Model
from magnus_mpc.packed import PackedFunction
from magnus_mpc.params import _TomlMixin, argument_type_error, check_range, check_types
from magnus_mpc.site import WindProfile

__all__ = [
    "UPDATE_CHANNELS",
    "SigmaPointFilter",
    "UKFConfig",
    "UnscentedKalmanEstimator",
    "UpdateRecord",
]

#: Channels used as measurement updates (load cell and tachometer are inputs).
UPDATE_CHANNELS: tuple[str, ...] = (GNSS_POS, GNSS_VEL, WINCH_LENGTH, WINCH_SPEED, ANEMOMETER)
_INPUT_CHANNELS = (LOAD_CELL, TACHOMETER)
_CHANNEL_RANK = {ch: i for i, ch in enumerate(UPDATE_CHANNELS)}
#: Actuator readings passed through to ``Estimate.extra``: drum rope speed (m/s), rope
#: tension at the winch (N) and the cylinder's spin (rad/s), as measured.
_WINCH_READINGS = {WINCH_SPEED: "v_d", LOAD_CELL: "F_winch", TACHOMETER: "w_cyl"}
#: Noisy continuous channels: bit-identical repeats mean a frozen sensor (the winch
#: encoder is quantized and may repeat honestly).
_STUCK_CHANNELS = (GNSS_POS, GNSS_VEL, ANEMOMETER, LOAD_CELL, TACHOMETER, WINCH_SPEED)
_DIM_X = 6
_EPS_T = 1e-9
_EPS = float(np.finfo(float).eps)
#: A state beyond these is a diverged filter (the rope is < 1 km, the ABM is slow).
_MAX_RANGE_M = 1e4
_MAX_SPEED_M_S = 100.0


def _measurement_tuple(measurements: Any) -> tuple[Any, ...]:
    """``measurements`` (an iterable that is no list or tuple) as a tuple; ``None``, a
    single ``Measurement`` or a non-iterable is a ``TypeError`` naming the type expected."""
    hint = {type(None): "pass [] for none",
            Measurement: "put a single one in a list"}.get(type(measurements), "")
    if not hint and not isinstance(measurements, (str, bytes)):
        try:
            return tuple(measurements)
        except TypeError:
            pass
    raise argument_type_error("UnscentedKalmanEstimator.step", "measurements", measurements,
                              "a sequence of Measurement (magnus_mpc.measurements), "
                              "possibly empty", hint)


@dataclass(frozen=True)
class UKFConfig(_TomlMixin):
    """Tuning of the unscented Kalman filter (SI units; loadable from TOML: the ``[ukf]``
    table of a ``simulate --config`` file by default, ``from_toml`` / ``to_toml``).

    The defaults are tuned on the full plant (``turbulent-10``: added mass, elastic
    rope, actuator lags) with the world's default sensors.

    Attributes
    ----------
    accel_psd_m2_s3 : float
        Spectral density of the white acceleration noise on each axis, m^2/s^3
        (model error: unmodelled forces, added mass, rope effects).
    wind_tau_s : float
        Time constant of the Gauss--Markov wind around its mean, s (> 0).
    wind_std_m_s : float
        Stationary standard deviation of the wind around its mean, m/s.
    mean_wind_tau_s : float
        Time constant of the slow drift of the mean wind (exponential average of
        the estimated wind; a plain running average until that much time has
        passed since the reset), s (> 0).
    gnss_pos_std_x_m, gnss_pos_std_z_m : float
        GNSS position noise, m (the default adds 1 cm to the receiver's 2 / 4 cm for
        the latency approximation and the model's error between samples).
    gnss_vel_std_x_m_s, gnss_vel_std_z_m_s : float
        GNSS velocity noise, m/s.
    winch_length_std_m : float
        Rope-length noise including the rope's stretch and sag (the model's rope
        is straight and rigid), m.
    winch_speed_std_m_s : float
        Rope-speed noise including elastic effects, m/s.
    anemometer_std_m_s : float
        Ground-anemometer noise *as a measurement of the ABM's wind* (includes the
        decorrelation between 10 m and the ABM's altitude), m/s per component.
    load_cell_std_N : float
        Load-cell noise when used as the force input, N.
    tachometer_std_rad_s : float
        Tachometer noise when used as the spin input, rad/s.
    rope_EA_N : float
        Axial stiffness of the rope, N (``inf`` = rigid). The winch length is compared
        with ``l_r / (1 + F_rw / EA)`` (the unstretched length of a straight rope
        under the load-cell tension).
    use_winch_length, use_winch_speed, use_anemometer : bool
        Whether these channels update the filter. The winch length is off by default:
        with an elastic rope it is the unstretched length, metres away from the
        straight-line distance at full load (the model's rope is rigid), and GNSS
        gives the position to centimetres anyway. The winch speed is off by default
        for the same reason: it is the drum's speed, and the rope's stretch rate
        (``l dT/dt / EA``, about 1 m/s in gusts at 200 m) separates it from the ABM's
        radial speed; with it on, the altitude error doubled on ``turbulent-10``.
    gate_probability : float
        Chi-square probability of the innovation gate, in (0.5, 1); 1 - p of good
        samples are rejected.
    reset_after_rejections : int
        Consecutive rejections of one channel that trigger a covariance reset (>= 1).
    rejection_inflation : float
        Factor (>= 1) on the covariance after a step in which a sample was rejected:
        a lone outlier costs little, while a model error that keeps the samples out
        of the gate opens it geometrically before the reset is needed.
    cov_floor : float
        Smallest eigenvalue kept in the covariance, SI units squared (> 0).
    cov_ceiling : float
        Largest eigenvalue kept in the covariance, SI units squared.
    sigma_alpha, sigma_beta, sigma_kappa : float
        Van der Merwe's scaled sigma-point parameters (dimensionless).
    max_step_s : float
        Longest RK4 step of the process model, s; longer intervals are split.
    max_latency_s : float
        Older samples are rejected as stale (counted), s.
    winch_reading_max_age_s : float
        The latest drum-speed, load-cell and tachometer readings are passed to the
        controller in ``Estimate.extra`` (``v_d`` m/s, ``F_winch`` N, ``w_cyl`` rad/s)
        while younger than this, s. The MPC takes ``w_cyl`` as the cylinder's actual spin
        instead of its drive model's prediction: on turbulent-10 (600 s, seeds 0-4) that
        raised the power from 0.878 to 0.888 of the reference, and with a dead spin drive
        (the fault matrix's ``spin_drive.failure``) the reel-in no longer overshoots
        (1.5 m/s past -6 m/s before).
    latency_model : {"rk4", "kinematic", "none"}
        How a late sample is compared with the state (see module doc): ``rk4``
        back-propagates through the model; ``kinematic`` moves the position back
        along the velocity (``p - tau v``) and keeps the velocity (no model forces:
        robust when the model's accelerations are wrong); ``none`` treats every
        sample as taken now.
    input_source : {"measured", "commanded"}
        Where the ABM-side inputs come from (see module doc).
    input_max_age_s : float
        Oldest load-cell / tachometer sample used as input, s.
    load_cell_offset_N, load_cell_offset_tau_s : float
        Load-cell offset check, N and s: the load cell's excess over the commanded winch
        force, low-passed with time constant ``load_cell_offset_tau_s``, past
        ``load_cell_offset_N`` marks the load cell as reading high, and that low-passed
        excess is then taken off its readings until it falls below half the threshold
        (counted in ``Estimate.extra["load_cell_offset_steps"]``). In steady operation the
        tension at the winch is the motor's force plus the drum's inertia, which averages
        out, so a lasting excess is the sensor's; a reading below the command is a winch
        that cannot deliver as often as a sensor and is left to the controller's winch
        watch. Read as the pull on the ABM, a load cell 2 kN high put the wind estimate up
        to 2.4 m/s high and the MPC shed its spin: the fault matrix's 30 s ``load_cell.bias``
        reeled out at 1.0-1.6 m/s against its twin's 3.0-4.2. 0 = off.
    load_cell_check_v_min_m_s, load_cell_check_v_max_m_s : float
        Drum speeds (the winch encoder's latest reading, m/s) between which the check
        learns; beyond them it holds what it has. There the winch's own speed limiter may
        brake the drum with more tension than it is commanded: in the fault matrix's
        baseline overspeed row the drum held 5.5 m/s with 53 kN read against 49 kN
        commanded, and a check learning there took 3.8 kN off a true reading.
    init_pos_std_m, init_vel_std_m_s, init_wind_std_m_s : float
        Initial (and reset) standard deviations, m, m/s, m/s.
    stuck_after : int
        This many bit-identical consecutive samples of a noisy channel (GNSS, anemometer,
        load cell, tachometer, winch speed) mark it frozen: rejected as ``stuck``
        (counted) until it changes; 0 = off, count.
    history_length : int
        Records kept of sample fates, joint NIS values and step times (a bounded
        memory for long runs), count.
    added_mass : bool
        The process model accelerates the ABM's mass plus the cylinder's added mass
        (``magnus_mpc.params.displaced_air_mass``, 238 kg for the study's cylinder) with the model's
        forces, as the truth plant's ``added_mass`` effect does; off, the study's model
        (150 kg). The MPC and the optimizer keep the study's model either way. Measured on
        turbulent-10 (MPC + UKF, full plant, 600 s): seeds 0-4 0.9090 of the reference's
        power against 0.8954, every seed better, drum speed at most 4.52 m/s (seed 0) and
        rope force at most 50.74 kN (off: seed 2 at 4.73 m/s and 51.67 kN); seeds 0-19
        0.9028 against 0.8963 (16 of 20 better, +0.65 +- 0.44 points), but 6 of the 20
        runs past 4.5 m/s or 51 kN against 4 (up to 4.68 m/s and 51.88 kN). On the fault
        matrix's MPC rows (90 s) it is worse under faults: the drum passes 4 m/s by 0.96 /
        0.63 / 0.69 m/s in the GNSS dropout, 50-year gust and overspeed rows (0.46 m/s in
        each without it), the rope force 50 kN by 3.98 / 1.38 kN in the first two
        (0.84 kN); the spin-drive-failure row, 3.07 m/s and 7.21 kN past before the guard
        shed a negative spin and the dead drive's solves were linearized along the plan, is
        0.50 m/s and 0.93 kN past. Off by default.
    """

    accel_psd_m2_s3: float = 0.1
    wind_tau_s: float = 2.0
    wind_std_m_s: float = 1.0
    mean_wind_tau_s: float = 120.0
    gnss_pos_std_x_m: float = 0.03
    gnss_pos_std_z_m: float = 0.05
    gnss_vel_std_x_m_s: float = 0.03
    gnss_vel_std_z_m_s: float = 0.05
    winch_length_std_m: float = 0.2
    winch_speed_std_m_s: float = 0.15
    anemometer_std_m_s: float = 1.2
    load_cell_std_N: float = 50.0
    tachometer_std_rad_s: float = 0.05
    rope_EA_N: float = math.inf
    use_winch_length: bool = False
    use_winch_speed: bool = False
    use_anemometer: bool = True
    gate_probability: float = 0.9995
    reset_after_rejections: int = 5
    rejection_inflation: float = 2.0
    cov_floor: float = 1e-10
    cov_ceiling: float = 1e8
    sigma_alpha: float = 1.0
    sigma_beta: float = 2.0
    sigma_kappa: float = 0.0
    max_step_s: float = 0.02
    max_latency_s: float = 1.0
    winch_reading_max_age_s: float = 0.1
    latency_model: Literal["rk4", "kinematic", "none"] = "kinematic"
    input_source: Literal["measured", "commanded"] = "measured"
    input_max_age_s: float = 0.1
    load_cell_offset_N: float = 1000.0
    load_cell_offset_tau_s: float = 5.0
    load_cell_check_v_min_m_s: float = -6.0
    load_cell_check_v_max_m_s: float = 4.0
    init_pos_std_m: float = 1.0
    init_vel_std_m_s: float = 1.0
    init_wind_std_m_s: float = 2.0
    stuck_after: int = 3
    history_length: int = 200_000
    added_mass: bool = False

    def __post_init__(self) -> None:
        o = "UKFConfig"
        check_types(self)
        for name in ("accel_psd_m2_s3", "wind_std_m_s", "gnss_pos_std_x_m", "gnss_pos_std_z_m",
                     "gnss_vel_std_x_m_s", "gnss_vel_std_z_m_s", "winch_length_std_m",
                     "winch_speed_std_m_s", "anemometer_std_m_s", "load_cell_std_N",
                     "tachometer_std_rad_s"):
            check_range(o, name, getattr(self, name), 0.0, 1e6)
        for name in ("init_pos_std_m", "init_vel_std_m_s", "init_wind_std_m_s"):
            check_range(o, name, getattr(self, name), 0.0, 1e4, lo_open=True)
        check_range(o, "wind_tau_s", self.wind_tau_s, 0.0, 1e6, lo_open=True)
        check_range(o, "mean_wind_tau_s", self.mean_wind_tau_s, 0.0, 1e7, lo_open=True)
        check_range(o, "gate_probability", self.gate_probability, 0.5, 1.0, lo_open=True,
                    hi_open=True)
        if isinstance(self.reset_after_rejections, bool) or not isinstance(
                self.reset_after_rejections, int) or self.reset_after_rejections < 1:
            raise ValueError(f"{o}.reset_after_rejections must be an integer >= 1, got "
                             f"{self.reset_after_rejections!r}")
        check_range(o, "rope_EA_N", self.rope_EA_N, 0.0, math.inf, lo_open=True, allow_inf=True)
        check_range(o, "rejection_inflation", self.rejection_inflation, 1.0, 100.0)
        if isinstance(self.stuck_after, bool) or not isinstance(self.stuck_after, int) \
                or self.stuck_after < 0:
            raise ValueError(f"{o}.stuck_after must be an integer >= 0, got "
                             f"{self.stuck_after!r}")
        if isinstance(self.history_length, bool) or not isinstance(self.history_length, int) \
                or self.history_length < 1:
            raise ValueError(f"{o}.history_length must be an integer >= 1, got "
                             f"{self.history_length!r}")
        check_range(o, "cov_floor", self.cov_floor, 0.0, 1.0, lo_open=True)
        check_range(o, "cov_ceiling", self.cov_ceiling, self.cov_floor, 1e12, lo_open=True,
                    bound=f"cov_floor = {self.cov_floor:g}")
        check_range(o, "sigma_alpha", self.sigma_alpha, 0.0, 10.0, lo_open=True)
        check_range(o, "sigma_beta", self.sigma_beta, 0.0, 10.0)
        check_range(o, "sigma_kappa", self.sigma_kappa, -_DIM_X + 1e-6, 100.0)
        check_range(o, "max_step_s", self.max_step_s, 0.0, 1.0, lo_open=True)
        check_range(o, "max_latency_s", self.max_latency_s, 0.0, 60.0)
        check_range(o, "winch_reading_max_age_s", self.winch_reading_max_age_s, 0.0, 60.0)
        if self.latency_model not in ("rk4", "kinematic", "none"):
            raise ValueError(f"{o}.latency_model = {self.latency_model!r} is not one of "
                             "rk4, kinematic, none")
        if self.input_source not in ("measured", "commanded"):
            raise ValueError(f"{o}.input_source = {self.input_source!r} is not one of "
                             "measured, commanded")
        check_range(o, "input_max_age_s", self.input_max_age_s, 0.0, 60.0)
        check_range(o, "load_cell_offset_N", self.load_cell_offset_N, 0.0, 1e6)
        check_range(o, "load_cell_offset_tau_s", self.load_cell_offset_tau_s, 0.0, 1e4,
                    lo_open=True)
        check_range(o, "load_cell_check_v_min_m_s", self.load_cell_check_v_min_m_s, -100.0,
                    0.0)
        check_range(o, "load_cell_check_v_max_m_s", self.load_cell_check_v_max_m_s, 0.0,
                    100.0)

    #: The table of a ``simulate --config`` file that ``to_toml`` / ``from_toml`` use.
    _toml_section = "ukf"

    def to_dict(self) -> dict[str, Any]:
        """Plain ``{field: value}`` mapping (booleans and strings kept as they are)."""
        return asdict(self)

    # ----- derived matrices ----------------------------------------------------------------
    def channel_R(self, channel: str) -> np.ndarray:
        """Measurement-noise covariance of one update channel (its units squared)."""
        s = {
            GNSS_POS: (self.gnss_pos_std_x_m, self.gnss_pos_std_z_m),
            GNSS_VEL: (self.gnss_vel_std_x_m_s, self.gnss_vel_std_z_m_s),
            WINCH_LENGTH: (self.winch_length_std_m,),
            WINCH_SPEED: (self.winch_speed_std_m_s,),
            ANEMOMETER: (self.anemometer_std_m_s, self.anemometer_std_m_s),
        }[channel]
        # a zero std would make S singular when the state is also certain: floor it
        return np.diag(np.maximum(np.square(s), 1e-12))

    def enabled_updates(self) -> tuple[str, ...]:
        """The channels that update the filter with this configuration."""
        off = {WINCH_LENGTH: not self.use_winch_length, WINCH_SPEED: not self.use_winch_speed,
               ANEMOMETER: not self.use_anemometer}
        return tuple(ch for ch in UPDATE_CHANNELS if not off.get(ch, False))

    def initial_P(self) -> np.ndarray:
        """Initial (and reset) covariance of ``X``."""
        return np.diag([self.init_pos_std_m**2] * 2 + [self.init_vel_std_m_s**2] * 2
                       + [self.init_wind_std_m_s**2] * 2)


@dataclass(frozen=True)
class UpdateRecord:
    """One sample's fate (kept in ``UnscentedKalmanEstimator.history``).

    Attributes
    ----------
    t : float
        Time of the filter step that processed it, s.
    t_sample : float
        Sampling instant of the measurement, s.
    channel : str
        Channel name.
    nis : float
        Its normalized innovation squared (NaN for a non-finite sample).
    dof : int
        Its dimension (the chi-square degrees of freedom).
    status : str
        ``accepted``, ``rejected`` (gate), ``nonfinite``, ``stale``, ``future``, ``stuck``
        or ``reset``.
    """

    t: float
    t_sample: float
    channel: str
    nis: float
    dof: int
    status: str


@functools.cache
def _eye(n: int) -> np.ndarray:
    """A read-only ``n x n`` identity."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _chol_upper(A: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor (filterpy takes the rows of ``U`` with ``U^T U = A``)."""
    return np.linalg.cholesky(A).T


def _surely_within(Ps: np.ndarray, floor: float, ceiling: float) -> bool:
    """Whether the eigenvalues of the finite symmetric ``Ps`` are certainly in ``[floor,
    ceiling]``, with a margin that covers ``numpy.linalg.eigh``'s rounding (so that
    ``eigh`` would find them there too); ``False`` means "not certain".

    A Cholesky factorization of ``Ps - (floor + m) I`` that succeeds bounds the smallest
    eigenvalue from below by ``floor + m`` less the factorization's backward error, and
    then the trace bounds the largest. The margin ``m = 1024 n eps trace`` exceeds both
    the factorization's and ``eigh``'s error bounds (a small multiple of
    ``n eps ||Ps||_2 <= n eps trace``). One 6 x 6 factorization costs a fraction of an
    eigendecomposition.
    """
    n = Ps.shape[0]
    tr = float(Ps.trace())
    m = 1024.0 * n * _EPS * abs(tr)
    if not tr + m <= ceiling:  # also False for a NaN trace
        return False
    A = Ps - (floor + m) * _eye(n)
    _, info = _dpotrf(A.T, lower=1, clean=0, overwrite_a=1)  # A is symmetric: A.T is A
    return info == 0


def condition_covariance(P: np.ndarray, floor: float, ceiling: float) -> np.ndarray:
    """Symmetrize ``P`` and clip its eigenvalues to ``[floor, ceiling]`` (a non-finite
    ``P`` is returned as it is, for the caller to reject).

    The symmetrized ``P`` is returned as it is when its eigenvalues are already within
    the bounds: certified by a Cholesky factorization (``_surely_within``) where it can
    be, by the eigendecomposition otherwise (which then also does the clipping).
    """
    Ps = 0.5 * (P + P.T)
    if not np.isfinite(Ps).all():
        return Ps
    if Ps.ndim == 2 and Ps.shape[0] == Ps.shape[1] and _surely_within(Ps, floor, ceiling):
        return Ps
    w, V = np.linalg.eigh(Ps)
    if w[0] >= floor and w[-1] <= ceiling:
        return Ps
    w = np.clip(w, floor, ceiling)
    return (V * w) @ V.T


def _unscented(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray,
               noise_cov: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's ``unscented_transform`` with its default mean and residual: mean and
    covariance of the sigma points (rows) plus ``noise_cov``.

    Without its ``(N, N)`` diagonal weight matrix: ``np.dot(np.diag(Wc), y)`` is
    ``Wc[:, None] * y`` exactly (each entry is one product plus zeros), so for finite
    points the numbers are filterpy's. (With an infinite point filterpy's has NaN where
    this has an infinity: non-finite either way, which every caller rejects.)
    """
    x = np.dot(Wm, sigmas)
    y = sigmas - x[np.newaxis, :]
    P = np.dot(y.T, Wc[:, np.newaxis] * y)
    if noise_cov is not None:
        P += noise_cov
    return x, P


class _RobustPoints:
    """A filterpy sigma-point object whose Cholesky factorization cannot fail: a
    covariance it cannot factor is re-conditioned with a larger floor (counted).

    The points of the last ``(x, P)`` are kept: filterpy's ``predict`` draws them at its
    end and draws them again from the same ``x``, ``P`` at the next ``predict`` when no
    update came in between; the repeat returns a copy of the kept points (and counts the
    repair again if drawing them needed one, as the repeated factorization would). The
    repeat is recognized by the bytes of ``x`` and ``P`` (two ``bytes`` comparisons; a
    ``-0.0`` where ``0.0`` was redraws the same numbers).
    ``MerweScaledSigmaPoints`` with the default ``subtract`` is drawn with whole-array
    operations (the same arithmetic as its per-row loop, so the same numbers).
    """

    def __init__(self, points: Any, floor: float, ceiling: float) -> None:
        self.points, self.floor, self.ceiling = points, floor, ceiling
        self.Wm, self.Wc = points.Wm, points.Wc
        self.repairs = 0
        self._n_sigmas = int(points.num_sigmas())
        self._merwe = (type(points) is MerweScaledSigmaPoints
                       and points.subtract is np.subtract)
        if self._merwe:
            n = points.n
            lambda_ = points.alpha**2 * (n + points.kappa) - n
            self._scale = lambda_ + n  # filterpy factors (lambda + n) P
        #: ``(key, sigmas, repairs)`` of the last draw (the sigmas a copy; the key holds
        #: the shapes and bytes of ``x`` and ``P``), or None.
        self._last: tuple[tuple[Any, ...], np.ndarray, int] | None = None

    def num_sigmas(self) -> int:
        return self._n_sigmas

    def _draw(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """``points.sigma_points(x, P)`` (vectorized for Merwe's points)."""
        if not self._merwe:
            return np.asarray(self.points.sigma_points(x, P))
        pts = self.points
        n = pts.n
        if x.ndim != 1 or x.shape[0] != n or P.shape != (n, n):
            return np.asarray(pts.sigma_points(x, P))  # filterpy's checks and messages
        U = pts.sqrt(self._scale * P)
        sigmas = np.empty((2 * n + 1, n))
        sigmas[0] = x
        np.add(x, U, out=sigmas[1:n + 1])  # x - (-U) is x + U exactly
        np.subtract(x, U, out=sigmas[n + 1:])
        return sigmas

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """Sigma points (rows) of mean ``x`` and covariance ``P``."""
        x = np.asarray(x, dtype=float)
        P = np.asarray(P, dtype=float)
        last = self._last
        key = (x.shape, P.shape, x.tobytes(), P.tobytes())
        if last is not None and key == last[0]:
            self.repairs += last[2]
            return last[1].copy()
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            self._last = None
            return np.full((self._n_sigmas, len(x)), np.nan)  # the caller rejects it
        repaired = 0
        try:
            sigmas = self._draw(x, P)
        except np.linalg.LinAlgError:
            repaired = 1
            floor = max(self.floor, 1e-9 * float(np.max(np.abs(np.diag(P)))))
            sigmas = self._draw(x, condition_covariance(P, floor, self.ceiling))
        self.repairs += repaired
        self._last = (key, sigmas.copy(), repaired)
        return sigmas


class SigmaPointFilter(UnscentedKalmanFilter):
    """filterpy's ``UnscentedKalmanFilter`` with batched sigma-point maps.

    ``fx_batch(sigmas, dt, **fx_args)`` maps all sigma points (rows) at once;
    ``update_batch`` takes the measurement sigma points computed by the caller
    (one vectorized evaluation) instead of calling ``hx`` point by point; call
    ``redraw`` before a second update without a prediction in between.
    Everything else (sigma points, weights, unscented transform, prior/posterior
    bookkeeping) is filterpy's.

    Parameters
    ----------
    dim_x
        State dimension.
    fx_batch
        ``(sigmas (N, dim_x), dt, **kw) -> (N, dim_x)``.
    points
        A filterpy sigma-point object (e.g. ``MerweScaledSigmaPoints``).
    cov_floor, cov_ceiling
        Eigenvalue clip applied after predict and update (see ``condition_covariance``).
    """

    def __init__(self, dim_x: int, fx_batch: Callable[..., np.ndarray],
                 points: MerweScaledSigmaPoints, cov_floor: float = 1e-12,
                 cov_ceiling: float = 1e12) -> None:
        points = _RobustPoints(points, cov_floor, cov_ceiling)
        super().__init__(dim_x=dim_x, dim_z=1, dt=1.0, hx=None, fx=None, points=points)
        self.fx_batch = fx_batch
        self.cov_floor = cov_floor
        self.cov_ceiling = cov_ceiling

    def compute_process_sigmas(self, dt: float, fx: Any = None, **fx_args: Any) -> None:
        """Propagate all sigma points in one call of ``fx_batch``."""
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = np.asarray(self.fx_batch(sigmas, dt, **fx_args), dtype=float)

    def predict(self, dt: float | None = None, UT: Any = None, fx: Any = None,
                **fx_args: Any) -> None:
        """filterpy's predict, with the prior covariance conditioned before the points are
        redrawn from it.

        With filterpy's default mean and residual and no ``UT``, filterpy's steps are
        written out here with the same arithmetic (``_unscented``); otherwise filterpy's
        ``predict`` runs with the conditioning wrapped around the transform.
        """
        if UT is not None or self.x_mean is not None or self.residual_x is not np.subtract:
            def ut(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, Q: np.ndarray,
                   mean_fn: Any = None, residual_fn: Any = None
                   ) -> tuple[np.ndarray, np.ndarray]:
                x, P = (UT or _unscented_transform)(sigmas, Wm, Wc, Q, mean_fn, residual_fn)
                return x, condition_covariance(P, self.cov_floor, self.cov_ceiling)

            super().predict(dt=dt, UT=ut, fx=fx, **fx_args)
            return
        self.compute_process_sigmas(self._dt if dt is None else dt, fx, **fx_args)
        x, P = _unscented(self.sigmas_f, self.Wm, self.Wc, self.Q)
        self.x, self.P = x, condition_covariance(P, self.cov_floor, self.cov_ceiling)
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def innovation(self, z: np.ndarray, R: np.ndarray, sigmas_h: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(y, S, Pxz)`` of measurement ``z`` with sigma points ``sigmas_h`` (N, dim_z)."""
        zp, S = _unscented(sigmas_h, self.Wm, self.Wc, R)
        dx = self.sigmas_f - self.x
        dz = sigmas_h - zp
        Pxz = (dx * self.Wc[:, None]).T @ dz
        return z - zp, S, Pxz

    def update_batch(self, z: np.ndarray, R: np.ndarray, sigmas_h: np.ndarray) -> float:
        """Kalman update with precomputed measurement sigmas; returns the NIS."""
        y, S, Pxz = self.innovation(z, R, sigmas_h)
        SI = np.linalg.inv(S)
        K = Pxz @ SI
        self.x = self.x + K @ y
        self.P = condition_covariance(self.P - K @ S @ K.T, self.cov_floor, self.cov_ceiling)
        self.y, self.S, self.SI, self.K, self.z = y, S, SI, K, np.array(z)
        self.sigmas_h = sigmas_h
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        return float(y @ SI @ y)

    def redraw(self) -> None:
        """Redraw the sigma points from the current ``x``, ``P`` (before a second update
        between two predictions)."""
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)


#: Squares of the divergence limits, 1e-6 short of them: a sum of squares below one of
#: these has its ``hypot`` below the limit whatever the rounding.
_SANE_R2 = (_MAX_RANGE_M * (1.0 - 1e-6)) ** 2
_SANE_V2 = (_MAX_SPEED_M_S * (1.0 - 1e-6)) ** 2


def _surely_sane(x: float, z: float, vx: float, vz: float, wx: float, wz: float) -> bool:
    """Whether the state is certainly within the divergence limits (False for a NaN)."""
    return (x * x + z * z < _SANE_R2 and vx * vx + vz * vz < _SANE_V2
            and wx * wx + wz * wz < _SANE_V2)


def _variant(added: bool) -> str:
    """Name suffix that keeps the added-mass variants' compiled functions apart."""
    return "_am" if added else ""


def _transition_function(model: Model, n: int, added: bool = False) -> ca.Function:
    """``(X (6 x n), u, w_mean, p, dt, tau_w) -> X_next (6 x n)``: RK4 plus Gauss--Markov wind
    (``added``: with the cylinder's added mass, ``UKFConfig.added_mass``)."""
    sfx = _variant(added)
    rk4 = rk4_function(model.dynamics(smooth=True, with_added_mass=added), f"ukf_rk4{sfx}")
    X = ca.SX.sym("X", _DIM_X, n)
    u = ca.SX.sym("u", 2)
    wm = ca.SX.sym("w_mean", 2)
    p = ca.SX.sym("p", 6)
    dt = ca.SX.sym("dt")
    tau = ca.SX.sym("tau_w")
    a = ca.exp(-dt / tau)
    cols = []
    for j in range(n):
        xj = X[0:4, j]
        wj = X[4:6, j]
        cols.append(ca.vertcat(rk4(xj, u, wj, p, dt), wm + a * (wj - wm)))
    return ca.Function(f"ukf_f{n}{sfx}", [X, u, wm, p, dt, tau], [ca.horzcat(*cols)])


def _predict_function(model: Model, points: MerweScaledSigmaPoints, floor: float,
                      ceiling: float, added: bool = False) -> ca.Function:
    """One whole unscented prediction: ``(x, P, u, w_mean, p, dt, tau_w, Q) -> (x_prior,
    P_sym, X_next (6 x N), ok (2))``.

    The sigma points of Merwe's ``points`` (rows ``x``, ``x + U_k``, ``x - U_k`` of the
    upper Cholesky factor ``U`` of ``(lambda + n) P``, CasADi's symbolic ``chol``) go
    through ``_transition_function`` (the same model graph as ``_fx_batch``), then the
    unscented mean and covariance with ``points``' weights, plus ``Q``, symmetrized
    (``P_sym``). ``X_next`` are the points redrawn from ``(x_prior, P_sym)`` (columns).
    ``ok[0]`` is 1 when the result is usable: the pivots of ``U`` are positive (not where
    ``P`` is not positive definite), ``P_sym`` and the propagated points are finite and
    no point has a velocity component beyond 70 m/s (``_fx_batch``'s fast test: it would
    find no point to move kinematically); 0 otherwise (also for a NaN: comparisons with
    NaN are false). ``ok[1]`` is 1 when ``P_sym`` certainly needs no conditioning
    (``_surely_within`` in the graph: the pivots of ``P_sym - (floor + m) I`` are positive
    and ``trace + m <= ceiling``)."""
    n = _DIM_X
    N = int(points.num_sigmas())
    scale = points.alpha**2 * (n + points.kappa)  # lambda + n
    x = ca.SX.sym("x", n)
    P = ca.SX.sym("P", n, n)
    u = ca.SX.sym("u", 2)
    wm = ca.SX.sym("w_mean", 2)
    p = ca.SX.sym("p", 6)
    dt = ca.SX.sym("dt")
    tau = ca.SX.sym("tau_w")
    Q = ca.SX.sym("Q", n, n)

    def draw(xc: ca.SX, Pc: ca.SX) -> tuple[ca.SX, ca.SX]:
        U = ca.chol(scale * Pc)  # upper: U^T U = (lambda + n) P, as _chol_upper
        cols = [xc] + [xc + U[k, :].T for k in range(n)] + [xc - U[k, :].T for k in range(n)]
        return ca.horzcat(*cols), ca.diag(U)

    X, piv = draw(x, P)
    Xf = _transition_function(model, N, added)(X, u, wm, p, dt, tau)
    Wm = ca.DM(np.asarray(points.Wm, float))
    Wc = ca.DM(np.asarray(points.Wc, float))
    xm = ca.mtimes(Xf, Wm)
    Y = Xf - ca.repmat(xm, 1, N)
    Pm = ca.mtimes(ca.mtimes(Y, ca.diag(Wc)), Y.T) + Q
    Ps = 0.5 * (Pm + Pm.T)
    tr = ca.trace(Ps)
    m = 1024.0 * n * _EPS * ca.fabs(tr)
    cert = ca.diag(ca.chol(Ps - (floor + m) * ca.SX.eye(n)))
    Xn, _ = draw(xm, Ps)

    big = float(np.finfo(float).max)
    ok = _every(ca.vertcat(piv > 0.0, ca.vec(ca.fabs(Xf) <= big),
                          ca.vec(ca.fabs(Xf[2:4, :]) <= 70.0), ca.vec(ca.fabs(Ps) <= big)))
    certain = _every(ca.vertcat(cert > 0.0, tr + m <= ceiling))
    return ca.Function(f"ukf_predict{N}{_variant(added)}", [x, P, u, wm, p, dt, tau, Q],
                       [xm, Ps, Xn, ca.vertcat(ok, certain)])


def _every(conds: ca.SX) -> ca.SX:
    """1 when every entry of the 0/1 ``conds`` is 1 (a product; a NaN comparison is 0)."""
    out = ca.SX(1.0)
    for k in range(conds.numel()):
        out = out * conds[k]
    return out


def _measurement(ch: str, pos: Any, vel: Any, wind: Any, F_rw: Any, rope_EA_N: float,
                 profile: WindProfile, anemometer_height_m: float,
                 norm: Callable[[Any, Any], Any], stack: Callable[[list[Any]], Any]) -> Any:
    """Channel ``ch``'s measurement model, the one both update paths use: the rows (each
    over the sigma points) from the points' position, velocity and ABM wind (each 2 x N:
    NumPy arrays or CasADi ``SX``) and the winch's rope force ``F_rw`` (N).

    ``norm(a, b)`` is ``sqrt(a^2 + b^2)`` and ``stack`` stacks rows, in the caller's kind
    (``np.hypot`` / ``np.vstack``, or CasADi's). Winch length: the ABM's distance shortened
    by the rope's stretch under ``F_rw`` (``rope_EA_N``, N); winch speed: the radial
    velocity; anemometer: the ABM's wind scaled by ``profile``'s speed ratio between
    ``anemometer_height_m`` and the ABM's height (m)."""
    if ch == GNSS_POS:
        return pos
    if ch == GNSS_VEL:
        return vel
    lr = norm(pos[0, :], pos[1, :])
    if ch == WINCH_LENGTH:
        return stack([lr / (1.0 + F_rw / rope_EA_N)])
    if ch == WINCH_SPEED:
        return stack([(pos[0, :] * vel[0, :] + pos[1, :] * vel[1, :]) / lr])
    ratio = profile.speed(anemometer_height_m) / profile.speed(pos[1, :])
    return stack([wind[0, :] * ratio, wind[1, :] * ratio])


def _casadi_norm(a: Any, b: Any) -> Any:
    return ca.sqrt(a ** 2 + b ** 2)


def _casadi_rows(rows: list[Any]) -> Any:
    return ca.vertcat(*rows)


def _update_function(est: UnscentedKalmanEstimator, chans: tuple[str, ...]) -> ca.Function:
    """One joint update of one sample of each channel in ``chans`` (in that order), all
    accepted: ``(X (6 x N) prior points, x, P, z (m), tau (k), F_rw) -> (x_post, P_sym,
    nis (k), y (m), S (m x m), SI (m x m), K (6 x m), Z (m x N), nis_joint, ok (2))``.

    The measurement points are ``_measurement``'s, as in ``est._h``, on the columns of
    ``X``: position moved back along the velocity over each sample's ``tau`` (the
    ``kinematic`` latency model; ``tau = 0`` for none). Per sample, its NIS on its own
    block of ``S`` (the gate's test); the joint Kalman update as
    ``SigmaPointFilter.update_batch`` (``S^-1`` through the symbolic Cholesky factor of
    ``S``). ``ok[0]`` is 1 when ``S`` and every block factor (positive pivots) and the
    results are finite; ``ok[1]`` certifies ``P_sym`` within ``[cov_floor, cov_ceiling]``
    as in ``_predict_function``."""
    c = est.config
    n = _DIM_X
    N = est.n_sigma
    k = len(chans)
    dims = [est._R[ch].shape[0] for ch in chans]
    m = sum(dims)
    X = ca.SX.sym("X", n, N)
    x = ca.SX.sym("x", n)
    P = ca.SX.sym("P", n, n)
    z = ca.SX.sym("z", m)
    tau = ca.SX.sym("tau", k)
    F = ca.SX.sym("F_rw")
    Z = ca.vertcat(*(_measurement(ch, X[0:2, :] - tau[i] * X[2:4, :], X[2:4, :], X[4:6, :],
                                  F, c.rope_EA_N, est.profile, est.anemometer_height_m,
                                  _casadi_norm, _casadi_rows)
                     for i, ch in enumerate(chans)))  # position p - tau v, v kept
    R = ca.DM(est._joint_R(tuple(zip(chans, dims, strict=True))))
    Wm = ca.DM(np.asarray(est.points.Wm, float))
    Wc = ca.diag(ca.DM(np.asarray(est.points.Wc, float)))
    zp = ca.mtimes(Z, Wm)
    Yz = Z - ca.repmat(zp, 1, N)
    S = ca.mtimes(ca.mtimes(Yz, Wc), Yz.T) + R
    y = z - zp
    nis, pivots, j = [], [], 0
    for d in dims:
        L = ca.chol(S[j:j + d, j:j + d])  # upper: L^T L = S_i
        v = ca.solve(L.T, y[j:j + d])
        nis.append(ca.dot(v, v))
        pivots.append(ca.diag(L))
        j += d
    L = ca.chol(S)
    SI = ca.solve(L, ca.solve(L.T, ca.SX.eye(m)))
    dX = X - ca.repmat(x, 1, N)
    Pxz = ca.mtimes(ca.mtimes(dX, Wc), Yz.T)
    K = ca.mtimes(Pxz, SI)
    xp = x + ca.mtimes(K, y)
    Pp = P - ca.mtimes(ca.mtimes(K, S), K.T)
    Ps = 0.5 * (Pp + Pp.T)
    nis_joint = ca.mtimes(ca.mtimes(y.T, SI), y)
    tr = ca.trace(Ps)
    mg = 1024.0 * n * _EPS * ca.fabs(tr)
    cert = ca.diag(ca.chol(Ps - (c.cov_floor + mg) * ca.SX.eye(n)))
    big = float(np.finfo(float).max)
    nis_v = ca.vertcat(*nis)
    ok = _every(ca.vertcat(ca.diag(L) > 0.0, *[pv > 0.0 for pv in pivots],
                           ca.fabs(xp) <= big, ca.vec(ca.fabs(Ps) <= big),
                           ca.fabs(nis_v) <= big, ca.fabs(nis_joint) <= big))
    certain = _every(ca.vertcat(cert > 0.0, tr + mg <= c.cov_ceiling))
    name = "ukf_update_" + "_".join(chans)
    return ca.Function(name, [X, x, P, z, tau, F],
                       [xp, Ps, nis_v, y, S, SI, K, Z, nis_joint, ca.vertcat(ok, certain)])


def _backprop_function(model: Model, n: int, added: bool = False) -> ca.Function:
    """``(X (6 x n), u, p, tau) -> x(t - tau) (4 x n)``: one RK4 step backwards, wind held."""
    sfx = _variant(added)
    rk4 = rk4_function(model.dynamics(smooth=True, with_added_mass=added), f"ukf_rk4b{sfx}")
    X = ca.SX.sym("X", _DIM_X, n)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 6)
    tau = ca.SX.sym("tau")
    cols = [rk4(X[0:4, j], u, X[4:6, j], p, -tau) for j in range(n)]
    return ca.Function(f"ukf_b{n}{sfx}", [X, u, p, tau], [ca.horzcat(*cols)])


class UnscentedKalmanEstimator:
    """State and wind estimator (implements ``magnus_mpc.estimation.base.Estimator``).

    Parameters
    ----------
    model
        The controller's model (its parameters and smooth dynamics are used).
    config
        Tuning (default ``UKFConfig()``).
    profile
        Mean wind profile, used to relate the 10 m anemometer to the ABM's altitude
        (default: uniform, ratio 1).
    compiled
        Compile the batched process model to C (see ``magnus_mpc.packed``).
    anemometer_height_m
        Height of the ground anemometer, m.

    Notes
    -----
    Call ``reset(x0, wind0, t0)`` first, then ``step(t, u, measurements)`` at each
    control sample with the input applied since the previous call.
    """

    def __init__(self, model: Model | None = None, config: UKFConfig | None = None, *,
                 profile: WindProfile | None = None, compiled: bool = True,
                 anemometer_height_m: float = 10.0, fused_predict: bool = True,
                 fused_update: bool = True) -> None:
        self.model = model if model is not None else Model()
        self.config = config if config is not None else UKFConfig()
        if not isinstance(self.config, UKFConfig):
            raise ValueError(f"UnscentedKalmanEstimator.config must be a UKFConfig, got "
                             f"{type(config).__name__}")
        check_range("UnscentedKalmanEstimator", "anemometer_height_m", anemometer_height_m,
                    0.0, 1e3, lo_open=True)
        self.profile = profile if profile is not None else WindProfile(kind="uniform")
        #: ``(profile, speed at its reference height)``, m/s (filled by ``_shear``).
        self._speed_ref: tuple[WindProfile, float, bool] | None = None
        #: ``(profile, z, shear)`` of the last ``_shear`` call (it is asked 3-4 times a step,
        #: mostly at the same altitude).
        self._shear_last: tuple[WindProfile, float, float] | None = None
        #: ``Q`` by ``(dt, extra PSD)`` (the control step repeats a dozen distinct dts).
        self._Q_cache: dict[tuple[float, float], np.ndarray] = {}
        self.anemometer_height_m = float(anemometer_height_m)
        c = self.config
        self._p = self.model.params.vector()
        #: the ABM's inertia in the process model, kg (the load cell's noise as acceleration)
        self._mass = float(self.model.params.m_abm) + (
            self.model.params.displaced_air_mass_kg if c.added_mass else 0.0)
        self.points = MerweScaledSigmaPoints(_DIM_X, alpha=c.sigma_alpha, beta=c.sigma_beta,
                                             kappa=c.sigma_kappa, sqrt_method=_chol_upper)
        self.n_sigma = int(self.points.num_sigmas())
        am = c.added_mass
        self._f = PackedFunction(_transition_function(self.model, self.n_sigma, am), compiled)
        self._b = PackedFunction(_backprop_function(self.model, self.n_sigma, am), compiled)
        #: The whole prediction as one compiled call (None: filterpy's steps in NumPy).
        self._fp: PackedFunction | None = None
        if fused_predict and compiled:
            fp = PackedFunction(_predict_function(self.model, self.points, c.cov_floor,
                                                  c.cov_ceiling, am), compiled)
            self._fp = fp if fp.compiled else None
        self.ukf = SigmaPointFilter(_DIM_X, self._fx_batch, self.points, c.cov_floor,
                                    c.cov_ceiling)
        self._gate = {k: float(chi2.ppf(c.gate_probability, d))
                      for k, d in ((GNSS_POS, 2), (GNSS_VEL, 2), (WINCH_LENGTH, 1),
                                   (WINCH_SPEED, 1), (ANEMOMETER, 2))}
        self._R = {k: c.channel_R(k) for k in UPDATE_CHANNELS}
        #: Joint ``R`` by the ``(channel, dimension)`` of the accepted samples, in order.
        self._R_cache: dict[tuple[tuple[str, int], ...], np.ndarray] = {}
        self._use = {ch: ch in c.enabled_updates() for ch in UPDATE_CHANNELS}
        self._u_cur = np.zeros(2)
        #: The joint update of one sample per channel, by the channels in
        #: ``UPDATE_CHANNELS``' order: every subset of the enabled ones (empty: NumPy).
        self._fu: dict[tuple[str, ...], PackedFunction] = {}
        self._fu_profile = self.profile
        if fused_update and compiled and c.latency_model != "rk4":
            on = [ch for ch in UPDATE_CHANNELS if self._use[ch]]
            for r in range(1, len(on) + 1):
                for chans in itertools.combinations(on, r):
                    fu = PackedFunction(_update_function(self, chans), compiled)
                    if not fu.compiled:
                        self._fu.clear()
                        break
                    self._fu[chans] = fu
        self.reset(np.array([40.0, 40.0, 0.0, 0.0]), np.array([10.0, 0.0]))

    # ----- protocol --------------------------------------------------------------------
    def reset(self, x0: np.ndarray, wind0: np.ndarray, t0: float = 0.0) -> None:
        """Initialize at state ``x0`` (m, m/s), wind ``wind0`` (m/s) and time ``t0`` (s)."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        w0 = np.asarray(wind0, dtype=float).reshape(-1)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"UnscentedKalmanEstimator.reset: x0 must be 4 finite numbers "
                             f"[x, z, vx, vz], got {x0!r}")
        if w0.shape != (2,) or not np.all(np.isfinite(w0)):
            raise ValueError(f"UnscentedKalmanEstimator.reset: wind0 must be 2 finite numbers "
                             f"[v_wx, v_wz], got {w0!r}")
        check_range("UnscentedKalmanEstimator.reset", "t0", t0, -1e9, 1e9)
        self.ukf.x = np.concatenate([x0, w0])
        self.ukf.P = self.config.initial_P()
        self.ukf.redraw()
        self.t = float(t0)
        #: Mean wind brought to the profile's reference height, m/s (the mean at the
        #: ABM is this times ``speed(z) / speed(z_ref)``: it follows the shear).
        self.w_mean_ref = w0 / self._shear(float(x0[1]))
        self._elapsed = 0.0
        self.predict_failures = 0
        self.sigma_fallbacks = 0
        self.divergences = 0
        self._last_sane = (self.ukf.x.copy(), self.ukf.P.copy())
        self.ukf.points_fn.repairs = 0
        n_keep = self.config.history_length
        #: The last ``history_length`` samples' fates.
        self.history: deque[UpdateRecord] = deque(maxlen=n_keep)
        self.counts: dict[str, dict[str, int]] = {
            k: {"accepted": 0, "rejected": 0, "nonfinite": 0, "stale": 0, "future": 0,
                "stuck": 0,
                "reset": 0} for k in (*UPDATE_CHANNELS, *_INPUT_CHANNELS)}
        #: Sums of ``counts`` over the channels for ``estimate`` (None: to be recounted;
        #: ``_record`` is the only writer of the statuses summed).
        self._totals: tuple[int, int, int, int, int] | None = None
        self._consecutive = dict.fromkeys(UPDATE_CHANNELS, 0)
        self._last_input: dict[str, tuple[float, float]] = {}
        #: The load cell's low-passed excess over the command, N; whether it is taken off.
        self._lc_excess, self._lc_offset = 0.0, False
        self.load_cell_offset_steps = 0
        #: Per channel: the last sample's ``(shape, values as a list)`` and its repeats.
        self._last_value: dict[str, tuple[tuple[tuple[int, ...], list[float]], int]] = {}
        self._winch_reading: dict[str, tuple[float, float]] = {}
        self._velocity_fix_t: float | None = None
        self.last_nis: float | None = None
        self.last_nis_dof = 0
        #: Wall time of the last ``history_length`` steps, s.
        self.step_times_s: deque[float] = deque(maxlen=n_keep)
        #: ``(t, NIS, dof)`` of every joint update, s, 1, 1.
        self.joint_nis: deque[tuple[float, float, int]] = deque(maxlen=n_keep)

    def step(self, t: float, u: np.ndarray, measurements: Sequence[Measurement]) -> Estimate:
        """Advance to ``t`` (s) under ``u = [F_rw (N), w_cyl (rad/s)]`` applied since the
        last call, then update with the measurements that arrived (a sequence of
        ``magnus_mpc.measurements.Measurement``, possibly empty; anything else is a
        ``TypeError`` naming it)."""
        tic = time.perf_counter()
        t = float(t)
        if not math.isfinite(t) or t < self.t - _EPS_T:
            raise ValueError(f"UnscentedKalmanEstimator.step: t = {t!r} s must be finite and "
                             f">= the previous step's {self.t!r} s")
        u_cmd = np.asarray(u, dtype=float).reshape(-1)
        if u_cmd.shape != (2,) or not (math.isfinite(u_cmd[0]) and math.isfinite(u_cmd[1])):
            raise ValueError(f"UnscentedKalmanEstimator.step: u must be 2 finite numbers "
                             f"[F_rw N, w_cyl rad/s], got {u_cmd!r}")
        inputs, updates = self._sort(t, measurements)
        u_use, extra_q = self._input(t, u_cmd, inputs)
        self._predict(t - self.t, u_use, extra_q)
        self.t = t
        self._u_cur = u_use
        if updates and not self._update_fused(t, updates):
            self._update(t, u_use, updates)
        self._guard()
        est = self.estimate()
        self.step_times_s.append(time.perf_counter() - tic)
        return est

    # ----- results -----------------------------------------------------------------------
    def estimate(self) -> Estimate:
        """The current belief as an ``Estimate`` (``extra`` holds counters)."""
        x = self.ukf.x
        if self._totals is None:  # recounted after a sample's fate was recorded
            rej = nonfinite = resets = stale = stuck = 0
            for c in self.counts.values():  # one pass over the channels' counters
                rej += c["rejected"]
                nonfinite += c["nonfinite"]
                resets += c["reset"]
                stale += c["stale"]
                stuck += c["stuck"]
            self._totals = (rej, nonfinite, resets, stale, stuck)
        rej, nonfinite, resets, stale, stuck = self._totals
        shear = self._shear(float(x[1]))  # w_mean's components, as floats
        m0, m1 = self.w_mean_ref.tolist()
        extra = {
            "nis_dof": float(self.last_nis_dof),
            "nis_t": float(self.joint_nis[-1][0]) if self.joint_nis else math.nan,
            "nonfinite": float(nonfinite),
            "resets": float(resets),
            "stale": float(stale),
            "stuck": float(stuck),
            "predict_failures": float(self.predict_failures),
            "sigma_fallbacks": float(self.sigma_fallbacks),
            "divergences": float(self.divergences),
            "cov_repairs": float(self.ukf.points_fn.repairs),
            "load_cell_offset_steps": float(self.load_cell_offset_steps),
            "w_mean_x": m0 * shear,
            "w_mean_z": m1 * shear,
        }
        if self._velocity_fix_t is not None:
            extra["velocity_fix_age_s"] = self.t - self._velocity_fix_t
        # the winch's own readings, raw, for the controller's drum-side loop (the state
        # holds the ABM's rope speed; with an elastic rope the drum's differs)
        for ch, key in _WINCH_READINGS.items():
            got = self._winch_reading.get(ch)
            if got is not None and self.t - got[0] <= self.config.winch_reading_max_age_s:
                extra[key] = got[1]
                if ch == TACHOMETER:  # its sample time (the reading arrives late)
                    extra[key + "_t"] = got[0]
        return Estimate(self.t, x[:4].copy(), x[4:].copy(), self.ukf.P.copy(), self.last_nis,
                        rej, extra)

    def nees(self, x_true: np.ndarray, wind_true: np.ndarray) -> float:
        """Normalized estimation error squared of the current estimate against the truth
        (state m, m/s; wind m/s); chi-square with 6 degrees of freedom when consistent."""
        e = np.concatenate([np.asarray(x_true, float).reshape(-1),
                            np.asarray(wind_true, float).reshape(-1)]) - self.ukf.x
        return float(e @ np.linalg.solve(self.ukf.P, e))

    # ----- internals ---------------------------------------------------------------------
    def _shear(self, z: float) -> float:
        """Mean-profile speed at altitude ``z`` (m) over that at the reference height."""
        pr = self.profile
        last = self._shear_last
        if last is not None and last[0] is pr and last[1] == z:
            return last[2]
        ref = self._speed_ref
        if ref is None or ref[0] is not pr:  # once per profile
            ref = self._speed_ref = (pr, float(pr.speed(pr.z_ref_m)), pr.kind == "uniform")
        zc = max(z, pr.z_floor_m)
        if ref[2]:  # uniform: speed(zc) is speed_m_s + 0.0 * zc, the ratio 1 (NaN off finite)
            shear = 1.0 if math.isfinite(zc) else math.nan
        else:
            shear = float(pr.speed(zc)) / ref[1]
        self._shear_last = (pr, z, shear)
        return shear

    @property
    def w_mean(self) -> np.ndarray:
        """Mean wind at the ABM's estimated altitude, m/s."""
        return self.w_mean_ref * self._shear(float(self.ukf.x[1]))

    def _guard(self) -> None:
        """Catch a diverged filter: back to the last sane state with the initial
        covariance added (counted as a divergence)."""
        x = self.ukf.x
        # a finite sum: every entry of P finite (one reduction; a sum that overflows
        # leaves it to the exact test)
        sane = x.shape == (_DIM_X,) and _surely_sane(*x.tolist()) \
            and math.isfinite(np.add.reduce(self.ukf.P, axis=None))
        if not sane:  # not certain: the exact test
            sane = bool(np.isfinite(x).all() and np.isfinite(self.ukf.P).all()
                        and float(np.hypot(x[0], x[1])) < _MAX_RANGE_M
                        and float(np.hypot(x[2], x[3])) < _MAX_SPEED_M_S
                        and float(np.hypot(x[4], x[5])) < _MAX_SPEED_M_S)
        if sane:
            self._last_sane = (x.copy(), self.ukf.P.copy())
            return
        self.divergences += 1
        x_ok, P_ok = self._last_sane
        self.ukf.x = x_ok.copy()
        self.ukf.P = condition_covariance(P_ok + self.config.initial_P(), self.config.cov_floor,
                                          self.config.cov_ceiling)
        self.ukf.redraw()

    def _fx_batch(self, sigmas: np.ndarray, dt: float, u: np.ndarray) -> np.ndarray:
        c = self.config
        w_mean = self.w_mean
        # every input written into the compiled function's own buffer (it is this
        # estimator's alone, but a copy or an unpickled one has fresh buffers), no copies
        X, u_in, wm_in, p_in, dt_in, tau_in = self._f.inputs()
        X.T[...] = sigmas  # X is 6 x N column-major: its transpose is sigmas' layout
        u_in[:, 0] = u
        wm_in[:, 0] = w_mean
        p_in[:, 0] = self._p
        dt_in[0, 0] = dt
        tau_in[0, 0] = c.wind_tau_s
        self._f.evaluate()
        out = self._f.outputs()[0].T.copy()  # (N, 6), C order: the rows are the points
        # all finite (a finite sum) and every |v| component <= 70 (so |v| < 100): no point
        # is bad, the test below would find none
        if math.isfinite(float(out.sum())) and float(np.abs(out[:, 2:4]).max()) <= 70.0:
            return out
        # a sigma point where the model is singular (relative wind near zero with the
        # cylinder spinning: the speed ratio and the lift polynomial explode) moves on
        # kinematically instead of poisoning the whole prior (counted)
        bad = ~np.isfinite(out).all(axis=1) | (
            np.hypot(out[:, 2], out[:, 3]) > _MAX_SPEED_M_S)
        if bad.any():
            self.sigma_fallbacks += int(bad.sum())
            sb = sigmas[bad]
            a = math.exp(-dt / c.wind_tau_s)
            out[bad] = np.hstack([sb[:, 0:2] + dt * sb[:, 2:4], sb[:, 2:4],
                                  w_mean + a * (sb[:, 4:6] - w_mean)])
        return out

    def _Q(self, dt: float, extra_accel_psd: float) -> np.ndarray:
        """Process noise over ``dt`` (s) with ``extra_accel_psd`` (m^2/s^3) added to the
        acceleration PSD (a copy of the cached matrix)."""
        key = (dt, extra_accel_psd)
        Q = self._Q_cache.get(key)
        if Q is None:
            if len(self._Q_cache) >= 64:
                self._Q_cache.clear()
            Q = self._Q_cache[key] = self._Q_new(dt, extra_accel_psd)
        return Q.copy()

    def _Q_new(self, dt: float, extra_accel_psd: float) -> np.ndarray:
        c = self.config
        q = c.accel_psd_m2_s3 + extra_accel_psd
        Q = np.zeros((_DIM_X, _DIM_X))
        for i in range(2):  # white-acceleration (continuous) noise, per axis
            Q[i, i] = q * dt**3 / 3.0
            Q[i, i + 2] = Q[i + 2, i] = q * dt**2 / 2.0
            Q[i + 2, i + 2] = q * dt
        qw = c.wind_std_m_s**2 * (1.0 - math.exp(-2.0 * dt / c.wind_tau_s))
        Q[4, 4] = Q[5, 5] = qw
        return Q

    def _predict(self, dt: float, u: np.ndarray, extra_q: float) -> None:
        if dt <= _EPS_T:
            self.ukf.redraw()  # an update may have moved x, P since the points were drawn
            return
        c = self.config
        n = max(1, math.ceil(dt / c.max_step_s - 1e-9))
        h = dt / n
        self.ukf.Q = self._Q(h, extra_q)
        x_before, P_before = self.ukf.x.copy(), self.ukf.P.copy()
        fused = True
        for _ in range(n):
            if not self._predict_fused(h, u):
                fused = False
                self.ukf.predict(dt=h, u=u)
        # a fused prediction's result is finite (its ok flag): tested after filterpy's only
        if not fused and not (np.isfinite(self.ukf.x).all() and np.isfinite(self.ukf.P).all()):
            # the model blew up on some sigma point (e.g. at the winch): hold the mean,
            # widen the covariance by the process noise, carry on (counted)
            self.predict_failures += 1
            self.ukf.x = x_before
            self.ukf.P = condition_covariance(P_before + n * self.ukf.Q, c.cov_floor,
                                              c.cov_ceiling)
            self.ukf.redraw()
        # the mean wind: a running average of the estimate over the time since the reset,
        # then an exponential average with time constant mean_wind_tau_s (so a wrong
        # initial wind does not bias the Gauss--Markov prior for minutes)
        self._elapsed += dt
        a = dt / min(self._elapsed, c.mean_wind_tau_s)
        # m + k (w / shear - m) per component, in Python floats (the same operations as
        # on the arrays)
        _, z, _, _, w0, w1 = self.ukf.x.tolist()
        shear = self._shear(z)
        k = min(a, 1.0)
        m0, m1 = self.w_mean_ref.tolist()
        self.w_mean_ref = np.array([m0 + k * (w0 / shear - m0), m1 + k * (w1 / shear - m1)])

    def _predict_fused(self, dt: float, u: np.ndarray) -> bool:
        """``ukf.predict(dt, u)`` as one compiled call (``_predict_function``); False, with
        nothing changed, where filterpy's steps must run instead: no compiled function, a
        replaced ``fx_batch``, points in hand that needed a repair, a ``P`` the symbolic
        Cholesky cannot factor, a non-finite result, or a point that may be one
        ``_fx_batch`` moves kinematically (the same test as its fast one)."""
        fp = self._fp
        ukf = self.ukf
        if fp is None or ukf.fx_batch != self._fx_batch:
            return False
        pf = ukf.points_fn
        last = pf._last
        if last is not None and last[2]:  # drawn through a repair: the NumPy path counts it
            return False
        x_in, P_in, u_in, wm_in, p_in, dt_in, tau_in, Q_in = fp.inputs()
        x_in[:, 0] = ukf.x
        P_in[...] = ukf.P
        u_in[:, 0] = u
        wm_in[:, 0] = self.w_mean
        p_in[:, 0] = self._p
        dt_in[0, 0] = dt
        tau_in[0, 0] = self.config.wind_tau_s
        Q_in[...] = ukf.Q
        fp.evaluate()
        xo, Ps, Xn, ok = fp.outputs()
        if ok[0, 0] != 1.0:
            return False
        x = xo[:, 0].copy()
        if ok[1, 0] == 1.0:
            # certainly within [floor, ceiling]: condition_covariance would return it as it
            # is, and the redrawn points are the function's
            P = Ps.copy()
            sigmas = Xn.T.copy()
            pf._last = None
        else:
            P = condition_covariance(Ps, ukf.cov_floor, ukf.cov_ceiling)
            sigmas = pf.sigma_points(x, P)
        ukf.x, ukf.P, ukf.sigmas_f = x, P, sigmas
        ukf.x_prior = x.copy()
        ukf.P_prior = P.copy()
        return True

    def _record(self, t: float, tm: float, ch: str, nis: float, dof: int, status: str) -> None:
        self.history.append(UpdateRecord(t, tm, ch, nis, dof, status))
        self.counts[ch][status] += 1
        self._totals = None
        if ch == GNSS_VEL and status in ("accepted", "reset"):
            self._velocity_fix_t = tm

    def _sort(self, t: float, measurements: Sequence[Measurement]
              ) -> tuple[list[Any], list[Any]]:
        if not isinstance(measurements, (tuple, list)):
            measurements = _measurement_tuple(measurements)
        inputs, updates = [], []
        c = self.config
        for m in measurements:
            if not isinstance(m, Measurement):  # cheap: this runs at 50 Hz
                raise argument_type_error(
                    "UnscentedKalmanEstimator.step",
                    f"measurements[{[id(v) for v in measurements].index(id(m))}]", m,
                    "a magnus_mpc.measurements.Measurement",
                    "make one with Measurement(sensor, t, value)")
            ch = m.sensor
            if ch not in self.counts:
                continue
            v = np.asarray(m.value, dtype=float)
            tm = float(m.t)
            vals = v.ravel().tolist()  # Python floats: cheaper tests on one or two numbers
            finite = all(map(math.isfinite, vals)) and math.isfinite(tm)
            if ch in _WINCH_READINGS and finite and tm <= t + _EPS_T:
                self._winch_reading[ch] = (tm, float(v[0]))
            if ch in UPDATE_CHANNELS and not self._use[ch]:
                continue
            dof = int(v.size)
            if not finite:
                self._record(t, tm, ch, math.nan, dof, "nonfinite")
                continue
            if tm > t + _EPS_T:
                self._record(t, tm, ch, math.nan, dof, "future")
                continue
            if t - tm > c.max_latency_s + _EPS_T:
                self._record(t, tm, ch, math.nan, dof, "stale")
                continue
            if c.stuck_after > 0 and ch in _STUCK_CHANNELS:
                last = self._last_value.get(ch)
                key = (v.shape, vals)  # equal lists: equal shapes and values, as (a == b).all()
                if last is not None and last[0] == key:
                    self._last_value[ch] = (key, last[1] + 1)
                else:
                    self._last_value[ch] = (key, 1)
                if self._last_value[ch][1] >= c.stuck_after:
                    self._record(t, tm, ch, math.nan, dof, "stuck")
                    continue
            (inputs if ch in _INPUT_CHANNELS else updates).append(m)
        return inputs, updates

    def _input(self, t: float, u_cmd: np.ndarray, inputs: list[Any]
               ) -> tuple[np.ndarray, float]:
        """Input over the interval and the extra acceleration PSD its noise adds."""
        c = self.config
        last_input = self._last_input
        prev = (last_input.get(LOAD_CELL), last_input.get(TACHOMETER))  # before this step's
        for m in inputs:
            old = last_input.get(m.sensor)
            if old is None or m.t >= old[0]:
                last_input[m.sensor] = (float(m.t), float(m.value[0]))
            self.counts[m.sensor]["accepted"] += 1
        # the input as Python floats (the same values; one array at the end)
        F_cmd, w = u_cmd.tolist()
        u = [max(F_cmd, 0.0), w]  # a rope cannot push: the plant clips a negative command
        if c.input_source == "commanded":
            return np.array(u), 0.0
        extra = 0.0
        dt = max(t - self.t, 1e-3)
        for i, ch in enumerate((LOAD_CELL, TACHOMETER)):
            new = last_input.get(ch)
            if new is None or t - new[0] > c.input_max_age_s + _EPS_T:
                continue
            old = prev[i]
            if old is not None and old[0] < new[0] and t - old[0] <= c.input_max_age_s + dt:
                u[i] = 0.5 * (old[1] + new[1])  # trapezoid over the interval
            else:
                u[i] = new[1]
            if i == 0:
                if c.load_cell_offset_N > 0.0:
                    u[0] = self._load_cell_offset(u[0], F_cmd, dt)
                u[0] = max(u[0], 0.0)
                extra = c.load_cell_std_N**2 * dt / self._mass**2
        return np.array(u), extra

    def _load_cell_offset(self, F_read: float, F_cmd: float, dt: float) -> float:
        """The load cell's reading ``F_read`` (N) with its offset taken off while it reads
        high against the command ``F_cmd`` (N) (see ``UKFConfig.load_cell_offset_N``)."""
        c = self.config
        drum = self._winch_reading.get(WINCH_SPEED)
        if drum is None or self.t - drum[0] > c.winch_reading_max_age_s or (
                c.load_cell_check_v_min_m_s <= drum[1] <= c.load_cell_check_v_max_m_s):
            a = 1.0 - math.exp(-dt / c.load_cell_offset_tau_s)
            self._lc_excess += a * (F_read - max(F_cmd, 0.0) - self._lc_excess)
        if self._lc_offset:
            self._lc_offset = self._lc_excess >= 0.5 * c.load_cell_offset_N
        else:
            self._lc_offset = self._lc_excess > c.load_cell_offset_N
        if not self._lc_offset:
            return F_read
        self.load_cell_offset_steps += 1
        return F_read - self._lc_excess

    def _h(self, ch: str, xs: np.ndarray, winds: np.ndarray) -> np.ndarray:
        """Measurement sigmas (N, m) of one channel (``_measurement``) from the points'
        position/velocity rows ``xs`` (N, 4) and wind rows ``winds`` (N, 2)."""
        return _measurement(ch, xs[:, 0:2].T, xs[:, 2:4].T, winds.T, self._u_cur[0],
                            self.config.rope_EA_N, self.profile, self.anemometer_height_m,
                            np.hypot, np.vstack).T

    def _joint_R(self, key: tuple[tuple[str, int], ...]) -> np.ndarray:
        """Block-diagonal measurement noise of the samples ``(channel, dimension)`` in
        order (cached, read-only)."""
        R = self._R_cache.get(key)
        if R is None:
            n = sum(d for _, d in key)
            R = np.zeros((n, n))
            k = 0
            for ch, d in key:
                R[k:k + d, k:k + d] = self._R[ch]
                k += d
            R.flags.writeable = False
            if len(self._R_cache) >= 64:
                self._R_cache.clear()
            self._R_cache[key] = R
        return R

    def _update_fused(self, t: float, updates: list[Any]) -> bool:
        """``_update(t, u, updates)`` as one compiled call (``_update_function``) when
        every sample is accepted; False, with nothing changed, where ``_update`` must run
        instead: no compiled function for these channels (two samples of one channel,
        ``rk4`` latency, no compiler, another profile), a sample outside its gate, a
        covariance that does not factor or a non-finite result."""
        fus = self._fu
        if not fus or self.profile is not self._fu_profile:
            return False
        if len(updates) == 1:
            order = [0]
        else:
            rank = _CHANNEL_RANK
            order = sorted(range(len(updates)), key=lambda i: rank[updates[i].sensor])
        fu = fus.get(tuple(updates[i].sensor for i in order))
        if fu is None:
            return False
        ukf = self.ukf
        X, x_in, P_in, z_in, tau_in, F_in = fu.inputs()
        X.T[...] = ukf.sigmas_f
        x_in[:, 0] = ukf.x
        P_in[...] = ukf.P
        F_in[0, 0] = self._u_cur[0]
        # each sample's latency as _update takes it (the first of equal rounded ones)
        taus: dict[float, float] = {}
        j = 0
        for r, i in enumerate(order):
            m = updates[i]
            tau = self._latency(t, m)
            if tau > 0.0:
                tau = taus.setdefault(round(tau, 9), tau)
            tau_in[r, 0] = tau
            v = m.value
            d = v.size
            z_in[j:j + d, 0] = v.ravel()
            j += d
        fu.evaluate()
        xp, Ps, nis, y, S, SI, K, Z, nis_joint, ok = fu.outputs()
        if ok[0, 0] != 1.0:
            return False
        gate = self._gate
        nis_of = {}
        for r, i in enumerate(order):
            nis_i = float(nis[r, 0])
            if not nis_i <= gate[updates[i].sensor]:
                return False  # a rejection: _update's bookkeeping (inflation, reset)
            nis_of[i] = nis_i
        x = xp[:, 0].copy()
        P = Ps.copy() if ok[1, 0] == 1.0 else condition_covariance(Ps, ukf.cov_floor,
                                                                   ukf.cov_ceiling)
        if order == sorted(order):
            y_, S_, SI_, K_, Z_ = y[:, 0].copy(), S.copy(), SI.copy(), K.copy(), Z.T.copy()
        else:  # filterpy's records in the samples' order
            perm = np.concatenate([np.arange(*self._block(updates, order, i))
                                   for i in range(len(updates))])
            y_, S_, SI_ = y[perm, 0], S[np.ix_(perm, perm)], SI[np.ix_(perm, perm)]
            K_, Z_ = K[:, perm], Z.T[:, perm]
        ukf.x, ukf.P = x, P
        ukf.y, ukf.S, ukf.SI, ukf.K = y_, S_, SI_, K_
        ukf.z = np.concatenate([np.asarray(m.value, float) for m in updates])
        ukf.sigmas_h = Z_
        ukf.x_post, ukf.P_post = x.copy(), P.copy()
        ukf._log_likelihood = ukf._likelihood = ukf._mahalanobis = None
        consecutive = self._consecutive
        for i, m in enumerate(updates):
            consecutive[m.sensor] = 0
            self._record(t, float(m.t), m.sensor, nis_of[i], m.value.size, "accepted")
        nj = float(nis_joint[0, 0])
        self.last_nis = nj
        self.last_nis_dof = int(z_in.shape[0])
        self.joint_nis.append((t, nj, int(z_in.shape[0])))
        return True

    @staticmethod
    def _block(updates: list[Any], order: list[int], i: int) -> tuple[int, int]:
        """Rows ``[start, stop)`` of sample ``i`` in the fused function's (sorted) order."""
        j = 0
        for r in order:
            d = updates[r].value.size
            if r == i:
                return j, j + d
            j += d
        raise IndexError(i)

    def _latency(self, t: float, m: Any) -> float:
        """How late sample ``m`` is at ``t`` (s) as the update compensates it: 0 for one
        within 1 us or with ``latency_model = "none"``. Samples whose latencies round to
        the same nanosecond share the first one's compensation."""
        tau = t - float(m.t) if self.config.latency_model != "none" else 0.0
        return tau if tau > 1e-6 else 0.0

    def _update(self, t: float, u: np.ndarray, updates: list[Any],
                force: Any = None) -> None:
        c = self.config
        ukf = self.ukf
        sig = ukf.sigmas_f
        back: dict[float, np.ndarray] = {}
        blocks = []
        for m in updates:
            tau = self._latency(t, m)
            if tau > 0.0:
                key = round(tau, 9)
                if key not in back:
                    if c.latency_model == "rk4":
                        flat = self._b(sig.T, u, self._p, tau)
                        back[key] = flat.reshape((4, self.n_sigma), order="F").T
                    else:
                        xb = sig[:, :4].copy()
                        xb[:, 0:2] -= tau * sig[:, 2:4]  # p - tau v, v kept
                        back[key] = xb
                xs = back[key]
            else:
                xs = sig[:, :4]
            blocks.append((m, self._h(m.sensor, xs, sig[:, 4:])))
        # gate each sample on its own innovation
        accepted, reset_now, inflate = [], None, False
        for m, sh in blocks:
            ch = m.sensor
            z = np.asarray(m.value, float)
            zp, S = _unscented(sh, ukf.Wm, ukf.Wc, self._R[ch])
            y = z - zp
            try:
                nis = float(y @ np.linalg.solve(S, y))
            except np.linalg.LinAlgError:
                nis = math.nan
            if not math.isfinite(nis):  # the filter's side broke, not the sample
                self._record(t, float(m.t), ch, nis, z.size, "nonfinite")
                continue
            if nis <= self._gate[ch] or m is force:
                self._consecutive[ch] = 0
                accepted.append((m, sh, nis))
                continue
            self._consecutive[ch] += 1
            if self._consecutive[ch] >= c.reset_after_rejections:
                self._consecutive[ch] = 0
                reset_now = (m, nis)
            else:
                self._record(t, float(m.t), ch, nis, z.size, "rejected")
                inflate = True
        if reset_now is not None:
            # the filter disagrees with a channel for too long: trust it again
            m, nis = reset_now
            self._record(t, float(m.t), m.sensor, nis, m.value.size, "reset")
            ukf.P = c.initial_P() + np.diag(np.diag(ukf.P))
            ukf.redraw()
            self._update(t, u, [m, *(a[0] for a in accepted)], force=m)
            return
        if inflate and c.rejection_inflation > 1.0:
            ukf.P = condition_covariance(ukf.P * c.rejection_inflation, c.cov_floor,
                                         c.cov_ceiling)
            ukf.redraw()
        if not accepted:
            return
        z = np.concatenate([np.asarray(m.value, float) for m, _, _ in accepted])
        sh = np.concatenate([b for _, b, _ in accepted], axis=1)  # hstack of 2-D blocks
        R = self._joint_R(tuple((m.sensor, m.value.size) for m, _, _ in accepted))
        x_before, P_before = ukf.x.copy(), ukf.P.copy()
        try:
            nis_joint = ukf.update_batch(z, R, sh)
        except np.linalg.LinAlgError:
            ukf.x = ukf.x * math.nan
        if not (np.isfinite(ukf.x).all() and np.isfinite(ukf.P).all()):
            ukf.x, ukf.P = x_before, P_before  # never let a bad update through
            for m, _, nis in accepted:
                self._record(t, float(m.t), m.sensor, nis, m.value.size, "nonfinite")
            return
        for m, _, nis in accepted:
            if m is not force:
                self._record(t, float(m.t), m.sensor, nis, m.value.size, "accepted")
        self.last_nis = nis_joint
        self.last_nis_dof = int(z.size)
        self.joint_nis.append((t, nis_joint, int(z.size)))
