"""Operating-envelope supervisor: a safe reel-in when the wind leaves the envelope.

``EnvelopeSupervisor`` wraps any controller. It keeps a running mean of the estimated wind
speed at the ABM (first-order filter, time constant ``EnvelopeConfig.window_s``). While the
mean stays at or below ``cut_out_m_s`` the wrapped controller flies; once it exceeds it the
supervisor takes over with a safe reel-in law and keeps it until the mean has stayed below
``resume_m_s`` for ``resume_hold_s`` seconds. It then reels back out (``safe-return``: rope
speed ``v_return``, the speed ratio steering the rope's elevation to
``resume_elevation_deg``) to ``l_resume_m`` and hands back. The MPC's stack sets both to
its reference's state at its shortest rope (the start of the reel-out), so the MPC resumes
next to its cycle instead of chasing it from the parking state. On handing back the
wrapped controller is restarted from the last applied input (its plan and reference
synchronization are stale; its counters are kept). Wind rising past the cut-out again
during the return starts a new safe reel-in.

The safe law holds a low speed ratio (at most ``omega_safe``, and less where the pull
would pass ``force_fraction`` of the rope's strength, a bound that rises toward
``storm_force_fraction`` as the rope's elevation falls below ``storm_elevation_deg``: the
cylinder's lift and drag both scale with the relative wind squared; in 26 m/s the force
bound settles the speed ratio near 0.35 and the rope's elevation near 50 degrees, while in
a 40 m/s storm the drag alone takes most of the 60 % and only the higher bound leaves
lift), reels in at ``v_reel_in`` down to
``l_park_m`` and then holds the rope still. The winch force is the model's pull along the
rope (the same inversion as the heuristic's winch loop, ``magnus_mpc.control.winch``) plus
a stiff proportional-integral rope-speed loop in force units on the drum's measured speed
(``Estimate.extra["v_d"]``, else the estimated rope speed): beyond the envelope the wind
estimate lags and a few kN of model error must not become metres per second of rope speed
(a loop on the ABM's 150 kg alone gives only ~300 N per m/s). The pull is evaluated at the
spin the cylinder has, not the one commanded: the drive needs seconds to shed the flight
spin, and a force sized for the commanded spin would drag the ABM in past the reel-in
limit while the spin is still rising, or let it run out while it is still falling. That
spin is followed as a rate-limited response (``spin_accel_rad_s2``) starting from the
wrapped controller's last (or assumed, ``Command.info["w_cyl_assumed"]``) spin. When the
force it needs would break the rope's strength, the spin command is cut to zero. Close to
the altitude limit it stops reeling in (a hold, not latched); with no usable estimate
(non-finite, or the rope shorter than 1 m) it holds its last command (``safe-hold``).
Everything is judged on the estimate; the supervisor never sees the world.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from magnus_mpc.control.base import Command, Controller, running_mean
from magnus_mpc.control.winch import RopeForceSolver
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.model import Model
from magnus_mpc.params import Limits, _TomlMixin, check_range, check_types

__all__ = ["SAFE_MODES", "EnvelopeConfig", "EnvelopeSupervisor"]

#: Command modes of the safe law.
SAFE_MODES: tuple[str, ...] = ("safe-reel-in", "safe-park", "safe-return", "safe-hold")


@dataclass(frozen=True)
class EnvelopeConfig(_TomlMixin):
    """Where the operating envelope ends and how the machine is made safe beyond it.

    Loadable from and written to TOML: the ``[envelope]`` table of a ``simulate --config``
    file by default (``from_toml`` / ``to_toml``; a ``None`` field is left out and reads
    back as ``None``).

    Attributes
    ----------
    cut_out_m_s : float
        Running-mean wind speed at the ABM above which the safe law takes over, m/s. The
        power-curve campaign flies every hard limit from 8 to 20 m/s; 25 m/s leaves
        turbulent-18 (sigma 2.3 m/s) its gusts.
    resume_m_s : float
        The running mean must fall below this to hand back, m/s (< ``cut_out_m_s``).
    window_s : float
        Time constant of the running mean, s.
    resume_hold_s : float
        How long the mean must stay below ``resume_m_s`` before handing back, s.
    v_reel_in : float
        Rope-speed command of the safe reel-in, m/s (< 0).
    l_park_m : float
        Rope length at which the reel-in stops and the rope is held, m.
    omega_safe : float
        Largest speed ratio of the safe law, dimensionless.
    force_fraction : float
        The safe law's spin is cut so that the model's steady pull along the rope (before
        the speed loop's correction) stays below this fraction of the rope-strength cap,
        dimensionless (its reserve for gusts). In the storm test (26 m/s) the ABM-side
        force of the steady reel-in stayed at or below 30.4 kN, 61 % of the strength;
        reversing the drum at the trip (it was reeling out at 2.5 m/s) peaked at 43.1 kN.
    storm_elevation_deg, storm_elevation_ramp_deg : float
        Below ``storm_elevation_deg`` of rope elevation (deg) the spin's force bound rises
        from ``force_fraction`` toward ``storm_force_fraction``, reached
        ``storm_elevation_ramp_deg`` (deg, > 0) lower: in a storm the cylinder's drag alone
        comes near the 60 % bound (about 35-39 kN at 40 m/s), the spin was cut to zero and
        with no lift the rope's elevation fell until the ABM hit the ground. Measured (calm
        10 m/s ramped over 5-25 s to the peak, full plant, MPC, true state, 300 s; lowest
        altitude): peak 35 m/s 49.4 -> 174.5 m; 40 m/s ground contact at ~70 s -> 139.9 m
        (140.5 m with the UKF);
        45 m/s ground contact -> 48.3 m (the rope at ~5 deg, 44-50 kN); 50 m/s ground
        contact either way (the drag alone passes the rope's strength); 26 and 30 m/s
        unchanged (the elevation stays above 35 deg). With ``storm_force_fraction`` 0.85
        the 45 m/s run hit the ground; 0.95 gave 48.9 m.
    storm_force_fraction : float
        The force bound's fraction of the rope-strength cap at and below
        ``storm_elevation_deg - storm_elevation_ramp_deg``, dimensionless, in
        [``force_fraction``, 1].
    v_return : float
        Rope-speed command of the return to flight, m/s (> 0).
    omega_return : float
        Speed ratio of the return at the target elevation, dimensionless.
    elevation_gain : float
        Change of the return's speed ratio per degree of elevation below the target,
        1/deg (the speed ratio stays within [0, 2 ``omega_return``]).
    resume_elevation_deg : float or None
        Rope elevation the return steers to, deg; ``None``: none (the speed ratio is
        ``omega_return``). ``build_stack`` sets it with ``l_resume_m``.
    l_resume_m : float or None
        Rope length at which the return hands back to the wrapped controller, m; ``None``:
        the parking length (``build_stack`` sets the MPC reference's shortest rope). At or
        below the parking length the hand-back comes as soon as the calm hold ends.
    z_margin_m : float
        The reel-in stops when the ABM is this close to ``Limits.z_min``, m.
    speed_gain_N_s_m : float
        Proportional gain of the rope-speed loop, N s/m.
    speed_integral_N_m : float
        Integral gain of the rope-speed loop, N/m (its term is capped at
        ``integral_max_N``).
    integral_max_N : float
        Largest magnitude of the integral term, N.
    spin_accel_rad_s2 : float or None
        Spin acceleration the safe law assumes of the cylinder's drive, rad/s^2; ``None``:
        an ideal drive (the spin is the command), unless ``build_stack`` fills in the
        scenario's drive. The measured spin (``Estimate.extra["w_cyl"]``) replaces the
        assumption when an estimator gives it.
    """

    cut_out_m_s: float = 25.0
    resume_m_s: float = 20.0
    window_s: float = 5.0
    resume_hold_s: float = 60.0
    v_reel_in: float = -3.0
    l_park_m: float = 400.0
    omega_safe: float = 0.5
    force_fraction: float = 0.6
    storm_elevation_deg: float = 30.0
    storm_elevation_ramp_deg: float = 10.0
    storm_force_fraction: float = 0.9
    v_return: float = 2.0
    omega_return: float = 2.0
    l_resume_m: float | None = None
    elevation_gain: float = 0.1
    resume_elevation_deg: float | None = None
    z_margin_m: float = 20.0
    speed_gain_N_s_m: float = 5000.0
    speed_integral_N_m: float = 2000.0
    integral_max_N: float = 10_000.0
    spin_accel_rad_s2: float | None = None

    def __post_init__(self) -> None:
        o = "EnvelopeConfig"
        check_types(self)
        check_range(o, "cut_out_m_s", self.cut_out_m_s, 0.0, 100.0, lo_open=True)
        default = ("; resume_m_s is at its default, set it below that too"
                   if self.resume_m_s == EnvelopeConfig.resume_m_s else "")
        check_range(o, "resume_m_s", self.resume_m_s, 0.0, self.cut_out_m_s, lo_open=True,
                    hi_open=True, bound=f"cut_out_m_s = {self.cut_out_m_s:g} m/s{default}")
        check_range(o, "window_s", self.window_s, 0.0, 3600.0, lo_open=True)
        check_range(o, "resume_hold_s", self.resume_hold_s, 0.0, 86400.0)
        check_range(o, "v_reel_in", self.v_reel_in, -50.0, 0.0, hi_open=True)
        check_range(o, "l_park_m", self.l_park_m, 0.0, 1e5, lo_open=True)
        check_range(o, "omega_safe", self.omega_safe, 0.0, 7.0)
        check_range(o, "force_fraction", self.force_fraction, 0.0, 1.0, lo_open=True)
        check_range(o, "storm_elevation_deg", self.storm_elevation_deg, 0.0, 90.0)
        check_range(o, "storm_elevation_ramp_deg", self.storm_elevation_ramp_deg, 0.0, 90.0,
                    lo_open=True)
        check_range(o, "storm_force_fraction", self.storm_force_fraction, self.force_fraction,
                    1.0, bound=f"force_fraction = {self.force_fraction:g}")
        check_range(o, "v_return", self.v_return, 0.0, 50.0, lo_open=True)
        check_range(o, "omega_return", self.omega_return, 0.0, 7.0)
        check_range(o, "elevation_gain", self.elevation_gain, 0.0, 10.0)
        if self.resume_elevation_deg is not None:
            check_range(o, "resume_elevation_deg", self.resume_elevation_deg, 0.0, 90.0)
        if self.l_resume_m is not None:
            check_range(o, "l_resume_m", self.l_resume_m, 0.0, 1e5, lo_open=True)
        check_range(o, "z_margin_m", self.z_margin_m, 0.0, 1e4)
        check_range(o, "speed_gain_N_s_m", self.speed_gain_N_s_m, 0.0, 1e6)
        check_range(o, "speed_integral_N_m", self.speed_integral_N_m, 0.0, 1e6)
        check_range(o, "integral_max_N", self.integral_max_N, 0.0, 1e6)
        if self.spin_accel_rad_s2 is not None:
            check_range(o, "spin_accel_rad_s2", self.spin_accel_rad_s2, 0.0, 1e6, lo_open=True)

    #: The table of a ``simulate --config`` file that ``to_toml`` / ``from_toml`` use.
    _toml_section = "envelope"

    def to_dict(self) -> dict[str, Any]:
        """Plain ``{field: value}`` mapping (``None`` kept; ``to_toml`` leaves it out)."""
        return asdict(self)


class EnvelopeSupervisor:
    """Fly ``inner`` inside the envelope, the safe reel-in law beyond it.

    Parameters
    ----------
    inner
        The controller that flies inside the envelope (``Controller`` protocol). Attributes
        the supervisor does not have (``counts``, ``config``, ...) are read from it.
    model, limits
        The controller's model and limits (the safe law's winch loop and caps).
    config
        Envelope settings.

    Attributes
    ----------
    trips : int
        Times the safe reel-in started in this run (a new trip during the return counts).
    safe_time_s : float
        Time spent under the safe law in this run, s.
    """

    def __init__(self, inner: Controller, model: Model, limits: Limits,
                 config: EnvelopeConfig | None = None) -> None:
        self.inner = inner
        self.model = model
        self.limits = limits
        self.envelope = env = config if config is not None else EnvelopeConfig()
        if not limits.v_r_min <= env.v_reel_in < 0.0:
            raise ValueError(f"EnvelopeConfig.v_reel_in = {env.v_reel_in} m/s must "
                             f"lie within [{limits.v_r_min}, 0) m/s (Limits.v_r_min)")
        if not 0.0 < env.v_return <= limits.v_r_max:
            raise ValueError(f"EnvelopeConfig.v_return = {env.v_return} m/s must "
                             f"lie within (0, {limits.v_r_max}] m/s (Limits.v_r_max)")
        if env.l_park_m >= limits.l_r_max:
            raise ValueError(f"EnvelopeConfig.l_park_m = {env.l_park_m} m must be below "
                             f"Limits.l_r_max = {limits.l_r_max} m")
        # a resume length at or below the parking length hands back as soon as the calm
        # hold ends (the turbulent-18 reference's shortest rope is 382 m, below the park)
        self.l_resume_m = env.l_resume_m if env.l_resume_m is not None else env.l_park_m
        if self.l_resume_m > limits.l_r_max:
            raise ValueError(f"EnvelopeConfig.l_resume_m = {env.l_resume_m} m must not "
                             f"exceed Limits.l_r_max = {limits.l_r_max} m")
        for name in ("omega_safe", "omega_return"):
            if getattr(env, name) > limits.omega_max:
                raise ValueError(f"EnvelopeConfig.{name} = {getattr(env, name)} must not exceed "
                                 f"Limits.omega_max = {limits.omega_max}")
        self.dt = float(inner.dt)
        self._winch = RopeForceSolver(model)
        self.reset()

    def __getattr__(self, name: str) -> Any:
        # only called for names the supervisor lacks: the wrapped controller's figures
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self) -> None:
        """Start a run inside the envelope with the wrapped controller reset."""
        self.inner.reset()
        self.safe = False
        self.returning = False
        self.trips = 0
        self.safe_time_s = 0.0
        self.wind_mean_m_s: float | None = None
        self._calm_since: float | None = None
        self._w_last = 0.0  # spin the cylinder is assumed to have, rad/s
        self._integral = 0.0  # integral term of the rope-speed loop, N
        self._u_last: np.ndarray | None = None  # the safe law's last command (N, rad/s)
        self._parked = False

    def _update_mean(self, wind: np.ndarray) -> float:
        speed = float(np.hypot(wind[0], wind[1]))
        if not math.isfinite(speed):
            return self.wind_mean_m_s if self.wind_mean_m_s is not None else 0.0
        self.wind_mean_m_s = running_mean(self.wind_mean_m_s, speed, self.dt,
                                          self.envelope.window_s)
        return self.wind_mean_m_s

    def step(self, t: float, estimate: Estimate) -> Command:
        """Set-points for the next interval (N, rad/s): the wrapped controller's, or the
        safe law's beyond the envelope."""
        c = self.envelope
        mean = self._update_mean(np.asarray(estimate.wind, float))
        if mean > c.cut_out_m_s and (not self.safe or self.returning):
            self.trips += 1
            self.safe, self.returning, self._calm_since = True, False, None
            self._integral, self._parked = 0.0, False
        elif self.safe and not self.returning:
            if mean >= c.resume_m_s:
                self._calm_since = None
            elif self._calm_since is None:
                self._calm_since = t
            if self._calm_since is not None and t - self._calm_since >= c.resume_hold_s:
                self.returning, self._integral = True, 0.0
        if self.returning and math.hypot(estimate.x[0], estimate.x[1]) >= self.l_resume_m:
            self.safe = self.returning = False
            restart = getattr(self.inner, "restart", None)
            if callable(restart):
                restart(u_last=self._u_last, w_actual=self._w_last)
            else:
                self.inner.reset()
        if not self.safe:
            cmd = self.inner.step(t, estimate)
            w = cmd.info.get("w_cyl_assumed", cmd.w_cyl)
            self._w_last = float(w) if math.isfinite(w) else self._w_last
            return cmd
        self.safe_time_s += self.dt
        return self._safe_command(estimate, mean)

    def _safe_command(self, estimate: Estimate, mean: float) -> Command:
        c, lim = self.envelope, self.limits
        x = np.asarray(estimate.x, float)
        wind = np.asarray(estimate.wind, float)
        l_r = math.hypot(x[0], x[1])
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(wind)) and l_r > 1.0):
            # no usable estimate: hold the last command, touch no state
            u = self._u_last if self._u_last is not None else np.array([lim.F_rw_min, 0.0])
            return Command(float(u[0]), float(u[1]), "safe-hold", {"wind_mean": mean})
        v_r = float(x[:2] @ x[2:]) / l_r
        if self.returning:
            mode, v_cmd, omega = SAFE_MODES[2], c.v_return, c.omega_return
            if c.resume_elevation_deg is not None:
                elev = math.degrees(math.atan2(x[1], x[0]))
                omega = float(np.clip(omega + c.elevation_gain * (c.resume_elevation_deg - elev),
                                      0.0, min(2.0 * c.omega_return, lim.omega_max)))
        else:
            # parked at the parking length: latched until the return (no chatter there);
            # close to the altitude limit: held, not latched
            self._parked = self._parked or l_r <= c.l_park_m
            if self._parked or x[1] <= lim.z_min + c.z_margin_m:
                mode, v_cmd, omega = SAFE_MODES[1], 0.0, c.omega_safe
            else:
                mode, v_cmd, omega = SAFE_MODES[0], c.v_reel_in, c.omega_safe
        v_d = estimate.reading("v_d")
        v_meas = v_d if v_d is not None else v_r
        err = v_meas - v_cmd  # > 0: reeling out faster than asked, pull harder
        vrel = math.hypot(wind[0] - x[2], wind[1] - x[3])
        w_cmd = min(omega * vrel / self.model.params.r_cyl, lim.w_cyl_max)
        F_cap = self._winch.force_cap(x, lim.F_r_max, lim.F_rw_max, self.dt)
        # the force bound of the spin: the reserve gives way to lift as the rope sinks
        low = (c.storm_elevation_deg - math.degrees(math.atan2(x[1], x[0]))
               ) / c.storm_elevation_ramp_deg
        frac = c.force_fraction + (c.storm_force_fraction - c.force_fraction) * min(
            max(low, 0.0), 1.0)
        if self._winch.force(x, w_cmd, wind, 0.0) > frac * F_cap:
            w_cmd = self._winch.spin_cut(x, w_cmd, wind, 0.0, frac * F_cap)[0]
        # the spin over this interval: the drive's rate-limited response to the command,
        # from the measured spin when the estimator passes one
        w_meas = estimate.reading("w_cyl")
        if w_meas is not None:
            self._w_last = w_meas
        step = math.inf if c.spin_accel_rad_s2 is None else c.spin_accel_rad_s2 * self.dt
        w_now = self._w_last + float(np.clip(w_cmd - self._w_last, -step, step))
        loop = c.speed_gain_N_s_m * err + self._integral
        F_req = self._winch.force(x, w_now, wind, 0.0) + loop
        if F_req > F_cap:  # shed lift as fast as the drive can
            w_cmd = 0.0
            w_now = self._w_last + float(np.clip(-self._w_last, -step, step))
            F_req = self._winch.force(x, w_now, wind, 0.0) + loop
        self._w_last = w_now
        F_cmd = min(max(F_req, lim.F_rw_min), F_cap)
        if F_cmd == F_req:  # conditional integration: no wind-up against the caps
            self._integral = float(np.clip(
                self._integral + c.speed_integral_N_m * err * self.dt,
                -c.integral_max_N, c.integral_max_N))
        self._u_last = np.array([F_cmd, w_cmd])
        return Command(F_cmd, w_cmd, mode,
                       {"v_r_cmd": v_cmd, "wind_mean": mean, "F_rw_required": F_req,
                        "w_cyl_assumed": w_now})
