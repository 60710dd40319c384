"""The study's heuristic strategy ("initial control strategy", spec section 7).

- **reel-out** (ascending): hold the rope speed at ``v_out`` (+4 m/s) and spin
  the cylinder at the speed ratio ``omega_out`` (4.51, the peak of ``Cl - Cd``).
- **reel-in** (descending): hold the rope speed at ``v_in`` (-6 m/s) and spin
  at ``w = K_cyl |x / z|`` (more lift when the ABM is low and far).
- switch to reel-in at ``z >= z_top`` (or when the rope nears ``l_r_max``) and
  back to reel-out at ``z <= z_bottom``.

The inner winch loop inverts the model along the rope: with ``e`` the rope
direction, ``F0`` the net force at zero rope force and ``m`` the ABM mass,
``dv_r/dt = (|v|^2 - v_r^2) / l_r + e.F0 / m - F_rw / m``, so the force that
gives the rope acceleration ``a_cmd = k_p (v_cmd - v_r) + k_i int(...)`` is
``F_rw = m (|v|^2 - v_r^2) / l_r + e.F0 - m a_cmd``. All forces come from
``magnus_mpc.model`` (no second copy of the equations). When that force would
exceed what the rope may carry (ABM-side ``|F_r| <= F_r_max``), the spin is
cut to the largest value whose required force fits, so ``v_r`` never runs past
``v_out``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magnus_mpc.aero import OMEGA_BEST_CL_MINUS_CD
from magnus_mpc.control.base import Command
from magnus_mpc.control.winch import RopeForceSolver, max_winch_force
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.model import Model
from magnus_mpc.params import Limits, check_range

__all__ = ["BaselineConfig", "BaselineController", "max_winch_force"]  # re-export



@dataclass(frozen=True)
class BaselineConfig:
    """Settings of the heuristic strategy.

    The defaults land the study's conditions (10 m/s uniform wind) near its
    40 kW: ``z_top`` = 500 m and ``z_bottom`` = 60 m are mid-range of the
    bounds the spec names (400-600 m, 50-100 m), leaving 28 m above the 32 m
    altitude limit for the turnaround; ``K_cyl`` = 1 rad/s is the order the
    spec names (the descent spin only keeps the ABM from diving, and more of it
    costs reel-in power).

    Attributes
    ----------
    dt : float
        Control period, s. The aerodynamic forces respond within about 0.06 s, so the
        rope-speed loop needs 50 Hz or more; at 10 Hz it overshoots the speed limits.
    v_out, v_in : float
        Rope-speed commands while reeling out (> 0) and in (< 0), m/s.
    omega_out : float
        Speed ratio while reeling out, dimensionless (<= 7).
    K_cyl : float
        Descent spin gain, rad/s (``w = K_cyl |x / z|``).
    spin_in_max : float
        Cap on the descent spin, rad/s.
    z_top, z_bottom : float
        Altitudes that switch to reel-in and to reel-out, m.
    l_r_margin : float
        Switch to reel-in this far before ``Limits.l_r_max``, m.
    k_p : float
        Proportional gain of the rope-speed loop, 1/s.
    k_i : float
        Integral gain of the rope-speed loop, 1/s^2. Off by default: the model inversion
        already holds the speed on the model, and an integrator overshoots the limits the
        commands sit on; switch it on against plant mismatch.
    integral_band : float
        The integrator runs only while ``|v_cmd - v_r|`` is below this, m/s.
    speed_margin : float
        The loop regulates to ``v_out - speed_margin`` and ``v_in + speed_margin``, m/s:
        the force is held over each control period while the aerodynamic forces change
        within it (their time constant, about 0.06 s, is close to the period), which
        overshoots the set-point by up to about 0.01 m/s when the spin ramps up.
    spin_candidates : int
        Spin values tried when the force limit binds (resolution of the spin cut).
    """

    dt: float = 0.02
    v_out: float = 4.0
    v_in: float = -6.0
    omega_out: float = OMEGA_BEST_CL_MINUS_CD
    K_cyl: float = 1.0
    spin_in_max: float = 20.0
    z_top: float = 500.0
    z_bottom: float = 60.0
    l_r_margin: float = 10.0
    k_p: float = 2.0
    k_i: float = 0.0
    integral_band: float = 0.3
    speed_margin: float = 0.02
    spin_candidates: int = 41

    def __post_init__(self) -> None:
        o = "BaselineConfig"
        check_range(o, "dt", self.dt, 0.0, 10.0, lo_open=True)
        check_range(o, "v_out", self.v_out, 0.0, 50.0, lo_open=True)
        check_range(o, "v_in", self.v_in, -50.0, 0.0, hi_open=True)
        check_range(o, "omega_out", self.omega_out, 0.0, 7.0)
        check_range(o, "K_cyl", self.K_cyl, 0.0, 1e3)
        check_range(o, "spin_in_max", self.spin_in_max, 0.0, 1e3)
        check_range(o, "z_bottom", self.z_bottom, 0.0, 1e4, lo_open=True)
        check_range(o, "z_top", self.z_top, self.z_bottom, 1e4, lo_open=True)
        check_range(o, "l_r_margin", self.l_r_margin, 0.0, 1e4)
        check_range(o, "k_p", self.k_p, 0.0, 100.0, lo_open=True)
        check_range(o, "k_i", self.k_i, 0.0, 100.0)
        check_range(o, "integral_band", self.integral_band, 0.0, 100.0)
        check_range(o, "speed_margin", self.speed_margin, 0.0, min(self.v_out, -self.v_in),
                    hi_open=True)
        check_range(o, "spin_candidates", self.spin_candidates, 2, 10_000)


class BaselineController:
    """The study's heuristic rule with a model-based inner winch loop.

    Parameters
    ----------
    model
        The controller's model of the machine.
    limits
        Operating limits (``F_r_max``, ``l_r_max``, ``v_r`` range, ``w_cyl_max``).
    config
        Strategy settings; see ``BaselineConfig`` for the chosen defaults.
    """

    def __init__(
        self,
        model: Model | None = None,
        limits: Limits | None = None,
        config: BaselineConfig | None = None,
    ) -> None:
        self.model = model if model is not None else Model()
        self.limits = limits if limits is not None else Limits()
        self.config = config if config is not None else BaselineConfig()
        c, lim = self.config, self.limits
        if not lim.v_r_min <= c.v_in < 0 < c.v_out <= lim.v_r_max:
            raise ValueError(
                f"BaselineConfig: rope-speed commands v_in = {c.v_in} and v_out = {c.v_out} "
                f"must lie within Limits [{lim.v_r_min}, {lim.v_r_max}] m/s"
            )
        if c.z_bottom <= lim.z_min:
            raise ValueError(
                f"BaselineConfig.z_bottom = {c.z_bottom} m must be above Limits.z_min = "
                f"{lim.z_min} m"
            )
        self.dt = c.dt
        self._winch = RopeForceSolver(self.model, batch=c.spin_candidates)
        self.reset()

    def reset(self) -> None:
        """Start in reel-out with a cleared integrator."""
        self.phase = "reel-out"
        self._integral = 0.0

    # ------------------------------------------------------------------------------------
    def _phase_for(self, x: np.ndarray) -> str:
        c = self.config
        l_r = math.hypot(x[0], x[1])
        if self.phase == "reel-out" and (x[1] >= c.z_top or l_r >= self.limits.l_r_max
                                         - c.l_r_margin):
            return "reel-in"
        if self.phase == "reel-in" and x[1] <= c.z_bottom:
            return "reel-out"
        return self.phase

    def step(self, t: float, estimate: Estimate) -> Command:
        """Rope-force and spin set-points for the next interval (N, rad/s)."""
        c, lim = self.config, self.limits
        x = np.asarray(estimate.x, dtype=float)
        wind = np.asarray(estimate.wind, dtype=float)
        new_phase = self._phase_for(x)
        if new_phase != self.phase:
            self.phase = new_phase
            self._integral = 0.0
        l_r = math.hypot(x[0], x[1])
        v_r = float(x[:2] @ x[2:]) / l_r
        v_cmd = c.v_out - c.speed_margin if self.phase == "reel-out" else c.v_in + c.speed_margin
        err = v_cmd - v_r
        a_cmd = c.k_p * err + c.k_i * self._integral
        F_cap = self._winch.force_cap(x, lim.F_r_max, lim.F_rw_max, c.dt)
        if self.phase == "reel-out":
            vrel = math.hypot(wind[0] - x[2], wind[1] - x[3])
            w_cmd = min(c.omega_out * vrel / self.model.params.r_cyl, lim.w_cyl_max)
            F_req = self._winch.force(x, w_cmd, wind, a_cmd)
            if F_req > F_cap:  # cut the spin to the largest value whose force fits
                w_cmd, F_req = self._winch.spin_cut(x, w_cmd, wind, a_cmd, F_cap)
        else:
            w_cmd = min(c.K_cyl * abs(x[0] / max(x[1], 1e-3)), c.spin_in_max, lim.w_cyl_max)
            F_req = self._winch.force(x, w_cmd, wind, a_cmd)

        F_cmd = min(max(F_req, lim.F_rw_min), F_cap)
        # conditional integration: only near the set-point and while the force is not
        # clipped, so the transients of a phase switch do not wind it up
        if F_cmd == F_req and abs(err) < c.integral_band:
            self._integral += err * c.dt
        return Command(F_cmd, w_cmd, self.phase,
                       {"v_r_cmd": v_cmd, "F_rw_required": F_req, "F_rw_cap": F_cap})
