"""The MPC's winch loop between solves, and its model of the cylinder drive.

Every ``MPCConfig.dt_guard`` seconds the plan's input is held and ``WinchGuard.step``
raises or lowers the winch force just enough to keep the rope speed inside its limits
(``magnus_mpc.control.mpc``'s module doc, "Between solves"): the speed guard, the
rope-strength cap, the rope-length stop, the spin cut when holding the speed needs more
than the rope may take, the winch watch (what the winch is seen to deliver) and the drum
damper. ``SpinDriveModel`` is the drive the controller assumes: first order with an
acceleration limit, inverted to command the spin the plan wants.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from magnus_mpc.control.winch import RopeForceSolver
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.model import Model
from magnus_mpc.params import Limits

if TYPE_CHECKING:
    from magnus_mpc.control.mpc import MPCConfig

__all__ = ["SpinDriveModel", "WinchGuard"]

#: Longest braking the rope-length stop integrates, s (a machine that has not stopped by
#: then counts the distance run so far, already far past any room it checks).
_STOP_HORIZON_S = 20.0


class SpinDriveModel:
    """The assumed cylinder drive: first order with time constant ``tau_s`` (s) and an
    acceleration limit ``accel_max`` (rad/s^2)."""

    def __init__(self, tau_s: float, accel_max: float) -> None:
        self.tau_s, self.accel_max = tau_s, accel_max
        #: sub-steps and decay factors per step length (``_steps``), and the inverse's
        #: decay factor per step length (``command``)
        self._cache: dict[float, tuple[int, float, float]] = {}
        self._command_cache: dict[float, float] = {}
        #: the last ``response``: its arguments (the same objects) and its answer
        self._memo: tuple[float, float, float, tuple[float, float]] | None = None

    def response(self, w0: float, w_cmd: float, h: float) -> tuple[float, float]:
        """Spin after ``h`` s under the held command ``w_cmd`` (rad/s) from ``w0`` (rad/s),
        and its mean over the interval, through the assumed drive (first order with an
        acceleration limit, exact per sub-step)."""
        memo = self._memo  # the guard's last call is often asked again at the step's end
        if memo is not None and memo[0] is w0 and memo[1] is w_cmd and memo[2] == h:
            return memo[3]
        tau, a = self.tau_s, self.accel_max
        n, dt, e = self._steps(h)
        w, total = w0, 0.0
        for _ in range(n):
            err = w_cmd - w
            if abs(err) > a * tau:  # saturated: constant acceleration (sub-step granularity)
                w_new = w + math.copysign(a * dt, err)
                total += 0.5 * (w + w_new) * dt
            else:
                w_new = w_cmd - err * e
                total += (w_cmd - err * tau / dt * (1.0 - e)) * dt
            w = w_new
        self._memo = (w0, w_cmd, h, (w, total / h))
        return w, total / h

    def _steps(self, h: float) -> tuple[int, float, float]:
        """``response``'s sub-steps over ``h`` s: their number, length (s) and
        linear decay factor; computed once per ``h``."""
        got = self._cache.get(h)
        if got is None:
            n = max(1, math.ceil(h / 0.005 - 1e-9))
            dt = h / n
            got = self._cache[h] = (n, dt, math.exp(-dt / self.tau_s))
        return got

    def command(self, w_target: float, w0: float, h: float) -> float:
        """Command (rad/s) that brings the assumed drive from ``w0`` to ``w_target`` in
        ``h`` seconds (inverse of its linear response; the drive's acceleration limit
        clips what that cannot reach)."""
        e = self._command_cache.get(h)
        if e is None:
            e = self._command_cache[h] = math.exp(-h / self.tau_s)
        return (w_target - w0 * e) / (1.0 - e)


class WinchGuard:
    """The winch loop between the MPC's solves (see the module doc).

    Parameters
    ----------
    model
        The controller's model (the rope force at a spin: ``RopeForceSolver``).
    limits
        The operating limits it guards.
    config
        ``magnus_mpc.control.mpc.MPCConfig``: the guard's gains and margins, the drive.
    w_max
        The spin bound, rad/s: the spin floor near the ground reaches up to ``-w_max``.
    floored
        Whether the spin floor near the ground applies (``MPCConfig.spin_floor_*``).
    """

    def __init__(self, model: Model, limits: Limits, config: MPCConfig, w_max: float,
                 floored: bool) -> None:
        self.model, self.limits, self.config = model, limits, config
        self.dt = config.dt_guard
        self.winch = RopeForceSolver(model)
        self.drive = SpinDriveModel(config.spin_drive_tau_s, config.spin_drive_accel_max)
        #: ``config.has_spin_drive`` (a property of the frozen config), read every step
        self.has_drive = config.has_spin_drive
        self._w_max = w_max
        self.floored = floored
        self.reset()

    def reset(self) -> None:
        """Forget the winch watch, the rope-length stop's state and the damper's low-pass."""
        self.F_avail: float | None = None  # what the winch is seen to deliver, N
        self._short_s = self._low_s = 0.0
        self.stop_mode = 0.0  # rope-length stop at the last step: 0 off, 1 its speed
        #                       ceiling binds, 2 it brakes with all
        self._v_d_lp: float | None = None

    def watch_winch(self, F_meas: float | None, F_last: float | None) -> None:
        """Update what the winch is seen to deliver from the load cell's ``F_meas`` (N)
        against the force last commanded, ``F_last`` (N; see
        ``MPCConfig.winch_shortfall_N``)."""
        c = self.config
        if c.winch_shortfall_N <= 0 or F_last is None or F_meas is None:
            return
        gap = F_last - F_meas
        if self.F_avail is None:
            self._short_s = self._short_s + self.dt if gap > c.winch_shortfall_N else 0.0
            if self._short_s >= c.winch_shortfall_s:
                self.F_avail = max(F_meas, self.limits.F_rw_min)
            return
        # watched: the cap probes upward while the winch follows, and drops back to what
        # it delivers once it has not for winch_shortfall_s (within a tenth of the detection
        # margin); a decelerating drum takes tension from the rope for a moment, so the
        # rope-length stop's braking does not count
        if gap > 0.1 * c.winch_shortfall_N:
            if not self.stop_mode:
                self._low_s += self.dt
                if self._low_s >= c.winch_shortfall_s:
                    self.F_avail = max(min(self.F_avail, F_meas), self.limits.F_rw_min)
        else:
            self._low_s = 0.0
            self.F_avail += c.winch_recovery_N_s * self.dt
            if self.F_avail >= self.limits.F_r_max:
                self.F_avail, self._short_s = None, 0.0

    def step(self, x: np.ndarray, u: np.ndarray, wind: np.ndarray, sigma: float,
             w_act: float | None, plan: tuple[float, float] | None,
             v_d: float | None = None, v_abm: float | None = None
             ) -> tuple[float, float, bool]:
        """One guard step from the estimated state ``x`` and wind ``wind`` (SI) on the
        plan's input ``u`` (N, rad/s): ``(F_rw, w_cyl, acted)``.

        ``sigma`` is the estimated turbulence (m/s: the margins), ``w_act`` the assumed
        actual spin (rad/s; ``None`` before the first), ``plan`` the plan's rope speed and
        its rate now (m/s, m/s^2; ``None``: no speed tracking), ``v_d`` the drum's
        measured speed (m/s) and ``v_abm`` the ABM's rope speed the damper compares it
        with (``damper_reference``; ``None``: the estimate's).

        ``u[1]`` is the spin wanted over the interval; with a modelled spin drive the
        command inverts the drive from the actual spin, and the winch force is computed at
        the spin the drive will actually deliver (its mean over the interval).
        """
        c, lim = self.config, self.limits
        F, w = float(u[0]), float(u[1])
        # the state and wind as Python floats (the same arithmetic as on NumPy's scalars)
        xs = x0, x1, x2, x3 = x.tolist()
        wx, wz = wind.tolist()
        vrel = math.hypot(wx - x2, wz - x3)
        w_om = lim.omega_max * vrel / self.model.params.r_cyl
        w_cap = min(w_om, lim.w_cyl_max)
        floor = self.spin_floor_at(x1, x3)
        w = float(min(max(w, -w_cap, floor), w_cap))  # np.clip, without its cost
        drive = self.has_drive and w_act is not None
        w_cmd, w_eff = self._delivered(w_act, w, drive)
        l_r = math.hypot(x0, x1)
        v_r = (x0 * x2 + x1 * x3) / l_r
        F0 = self.winch.force(x, w_eff, wind, 0.0)
        m = self.winch.m
        if plan is not None:  # follow the plan's rope speed: F = F0 - m a
            v_p, a_p = plan
            F = F0 - m * (a_p + c.speed_gain * (v_p - v_r))
        margin = c.guard_margin + c.guard_margin_per_sigma * sigma
        v_hi = v_lo = v_r
        if v_d is not None:  # the judged speed is the drum's: guard whichever is nearer
            v_hi, v_lo = max(v_r, v_d), min(v_r, v_d)
        cap = self.winch.force_cap(xs, lim.F_r_max - c.force_margin_per_sigma * sigma,
                                    lim.F_rw_max, self.dt)
        if self.F_avail is not None:  # the winch delivers less than asked: ask no more
            cap = min(cap, self.F_avail)
        # the rope-length stop: no faster than the ABM can still stop at, before the limit
        v_top = lim.v_r_max - margin
        v_stop, hard = (self.rope_stop(x, v_r, l_r, w_eff, wind, cap) if v_r > 0.0
                        else (math.inf, False))
        self.stop_mode = 2.0 if hard else 1.0 if v_stop < v_top else 0.0
        if hard:  # braking with everything now barely stops it in time
            if self.has_drive:  # the spin sheds at the drive's limit: brake at the cap
                w_cmd, _ = self._delivered(w_act, max(self.stop_spin(x, w_eff, wind), floor),
                                           drive)
                return max(cap, lim.F_rw_min), w_cmd, True
            # a spin that follows at once takes the lift with it, and the cap then throws
            # the ABM back: brake no harder than stops the model's ABM within this step
            a_stop = -v_r / self.dt
            F_stop = self.winch.force(x, w_eff, wind, a_stop)
            if F_stop <= cap:
                return max(F_stop, lim.F_rw_min), w_cmd, True
            w_stop = (self.winch.spin_cut(x, w_eff, wind, a_stop, cap)[0] if w_eff != 0.0
                      else w_eff)
            return max(cap, lim.F_rw_min), max(w_stop, floor), True
        a_up = c.guard_gain * (min(v_top, v_stop) - v_hi)
        a_dn = c.guard_gain * (lim.v_r_min + margin - v_lo)
        F_lo, F_hi = F0 - m * a_up, F0 - m * a_dn
        F_g = min(max(F, F_lo), F_hi)
        acted = F_g != F
        # damp the drum-rope-ABM mode: brake the drum when it runs ahead of the ABM (added
        # after the rope-strength cap: zero on average, it must not be clipped one-sided)
        v_ref = min(max(v_r if v_abm is None else v_abm, lim.v_r_min + margin),
                    lim.v_r_max - margin)
        damp = c.effective_drum_damping * (v_d - v_ref) if v_d is not None else 0.0
        if F_g > cap:
            acted = True
            # shed spin toward zero, from either sign: in a dive a negative spin pulls too
            # (a drive revived after a failure, MPC + added-mass UKF: 7.1 m/s and 57 kN
            # while only a positive spin was shed)
            if F_lo > cap and w_eff != 0.0:  # holding the speed needs more than the rope may take
                w_cut, _ = self.winch.spin_cut(x, w_eff, wind, a_up, cap)
                w_cmd, _ = self._delivered(w_act, w_cut, drive)
            elif self.F_avail is not None and w_eff != 0.0:
                # the winch cannot deliver the plan's force: shed spin so that the plan's
                # rope acceleration fits under what it delivers (else the ABM runs out
                # past the rope length)
                w_cut, _ = self.winch.spin_cut(x, w_eff, wind, (F0 - F_g) / m, cap)
                w_cmd, _ = self._delivered(w_act, w_cut, drive)
            F_g = cap
        return max(F_g + damp, lim.F_rw_min), w_cmd, acted

    def _delivered(self, w_act: float | None, w_tgt: float, drive: bool
                   ) -> tuple[float, float]:
        """The guard's spin command for the wanted spin ``w_tgt`` (rad/s) from the assumed
        actual spin ``w_act`` (rad/s), and the mean spin
        the drive delivers under it over one guard step (rad/s); both ``w_tgt`` without a
        modelled drive (``drive`` False)."""
        if not drive:
            return w_tgt, w_tgt
        lim, h = self.limits, self.dt
        cmd = float(min(max(self.drive.command(w_tgt, w_act, h), -lim.w_cyl_max),
                        lim.w_cyl_max))
        return cmd, self.drive.response(w_act, cmd, h)[1]

    def rope_stop(self, x: np.ndarray, v_r: float, l_r: float, w_eff: float,
                   wind: np.ndarray, F_brake: float) -> tuple[float, bool]:
        """The rope-length stop: a reel-out speed ceiling (m/s; ``inf`` while the limit
        is out of reach) and whether to brake with everything now.

        The stopping distance from ``v_r`` (m/s) is integrated with the winch braking at
        ``F_brake`` (N) and the spin shed from ``w_eff`` (rad/s) to zero at the drive's
        acceleration limit (at once without a modelled drive; a spin ``_stop_path`` keeps,
        which pulls less than none, counted as none), after the command's delay
        (one guard step plus the drive's lag); the pull at each spin comes from the model
        (``RopeForceSolver``) on the estimated state and wind. Once that distance passes
        half the room left to ``l_r_max - backoff_l_r``, the ceiling scales ``v_r`` down to
        stop within half of it; once it passes the room left to ``l_r_max - backoff_l_r /
        4``, the winch must brake at ``F_brake`` with the spin shed at once (``step``;
        without a modelled drive, no harder than stops the model's ABM within the step).
        (The model's mass leaves out the added mass and the drum: the spin cut that the
        ceiling asks for decelerates the machine several times more slowly than the model
        says, hence the hard stop.) Checked only within ``MPCConfig.stop_check_s`` of
        reel-out from the limit.
        """
        c = self.config
        room = self.limits.l_r_max - c.backoff_l_r - l_r
        if c.stop_check_s <= 0.0 or room > v_r * c.stop_check_s:
            return math.inf, False
        d = v_r * (self.dt + (c.spin_drive_tau_s if c.has_spin_drive else 0.0))
        solver = self.winch
        w0, pull = self._stop_path(x, w_eff, wind)
        rate = c.spin_drive_accel_max if c.has_spin_drive else math.inf
        h, t, v, m = 0.05, 0.0, v_r, solver.m
        last, t_zero = solver.batch - 1, abs(w0) / rate  # s: when the spin reaches zero
        while v > 0.0 and t < _STOP_HORIZON_S:
            # grid index of the spin w0 - rate t sign(w0) (until zero): 0 at w0, the last
            # one at zero (always the last for a kept spin, w0 = 0)
            k = last if t >= t_zero else min(round(t / t_zero * last), last)
            v += (float(pull[k]) - F_brake) / m * h
            d += max(v, 0.0) * h
            t += h
        hard = d >= room + 0.75 * c.backoff_l_r
        if d <= 0.5 * room:
            return math.inf, hard
        return (0.5 * v_r * room / d if room > 0.0 else 0.0), hard

    def _stop_path(self, x: np.ndarray, w_eff: float, wind: np.ndarray
                   ) -> tuple[float, np.ndarray]:
        """``(w0, pull)``: the spin the rope-length stop sheds from (rad/s) and the
        model's pull (N) at ``batch`` spins from ``w_eff`` down to zero.

        ``w0`` is ``w_eff`` where the model pulls harder there than at no spin (the last
        entry), else 0: the spin is kept and counted as none. In flight that sheds a
        positive spin and keeps a negative one, which lowers the pull. In a dive the
        relative wind comes from below and the signs swap: a negative spin pulls along the
        rope (51.8 kN at -20 rad/s against 0.9 kN at zero, the fault matrix's
        dead-spin-drive row with the added-mass UKF) and is shed, a positive one holds the
        ABM back and is kept.
        """
        solver = self.winch
        pull = solver.forces(x, solver.spin_grid(w_eff), wind, 0.0)
        return (w_eff if pull[0] > pull[-1] else 0.0), pull

    def stop_spin(self, x: np.ndarray, w_eff: float, wind: np.ndarray) -> float:
        """The spin the rope-length stop sheds ``w_eff`` toward (rad/s): zero where the
        model pulls harder at ``w_eff`` than at no spin, else ``w_eff`` itself (kept; see
        ``_stop_path``)."""
        return 0.0 if self._stop_path(x, w_eff, wind)[0] != 0.0 else w_eff

    def spin_floor(self, x: np.ndarray) -> float:
        """Lowest spin allowed at estimated state ``x`` (rad/s; see
        ``MPCConfig.spin_floor_height_m``), ``-inf`` where no floor applies."""
        return self.spin_floor_at(float(x[1]), float(x[3]))

    def spin_floor_at(self, z: float, v_z: float) -> float:
        """``spin_floor`` at altitude ``z`` (m) and climb rate ``v_z`` (m/s)."""
        if not self.floored:
            return -math.inf
        c = self.config
        z_e = z + c.spin_floor_lookahead_s * min(v_z, 0.0)
        f = (z_e - self.limits.z_min - c.spin_floor_height_m) / c.spin_floor_ramp_m
        return -self._w_max * min(max(f, 0.0), 1.0)

    def damper_reference(self, estimate: Estimate, v_d: float | None) -> float | None:
        """The ABM's rope speed the drum damper compares the drum with, m/s; ``None``:
        the estimate's.

        While the estimate's velocity fix (``Estimate.extra["velocity_fix_age_s"]``) is
        older than ``damping_fix_age_s``, the drum's own speed low-passed over
        ``damping_lowpass_s``: a dead-reckoned velocity drifts (a GNSS dropout of 10 s
        put it 1 m/s off, and the damper turned that into up to 7.1 kN of brake past the
        force cap), while the mode the damper is for (period 0.5-0.9 s) passes the
        low-pass's complement nearly whole.
        """
        if v_d is None:
            self._v_d_lp = None
            return None
        a = min(1.0, self.dt / self.config.damping_lowpass_s)
        self._v_d_lp = v_d if self._v_d_lp is None else self._v_d_lp + a * (v_d - self._v_d_lp)
        age = estimate.reading("velocity_fix_age_s")
        if age is None or age <= self.config.damping_fix_age_s:
            return None
        return self._v_d_lp
