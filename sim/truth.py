"""Full truth plant: the model plus what the study left out (spec section 8).

Built on ``magnus_mpc.model.model_terms`` (the one definition of the dynamics):
the ABM's forces come from the model's ``F_net_x``/``F_net_z`` terms; this
module only adds effects around them, each switchable in ``TruthConfig``:

- **winch drive** (``winch_drive``): the controller commands a rope-force
  set-point; the drive delivers ``F_m`` with a first-order response of
  bandwidth ``bandwidth_rad_s``, a rate limit and a force limit (the motor's
  rating, and a fault's cap), and a hardware drum-speed limit
  ``[v_hw_min, v_hw_max]`` beyond the operating rope-speed limits: the drive's
  speed limiter caps the drum's acceleration toward a limit at
  ``(v_lim - v) / hold_time_s`` with whatever force (within its rating) that
  takes, so the speed approaches the limit exponentially and holds it.
- **drum inertia** (``drum_inertia``): the drum and the motor's reflected
  inertia as an equivalent mass ``m_drum`` at the rope. With a rigid rope the
  rope tension then solves ``T = F_m + m_drum dv_r/dt`` together with the ABM's
  dynamics (closed form: the model's forces are affine in ``F_rw``); where that
  tension would be negative it is clipped to zero (a rigid rope cannot model
  the drum overrunning a slack rope; the elastic rope can).
- **rope elasticity** (``rope_elasticity``): the rope is a spring-damper
  ``T = max(0, k (l - L_u) + c (v_r - v_d))`` between the drum (paid-out length
  ``L_u``, speed ``v_d``) and the ABM, ``k = EA / L_u``, ``c = 2 zeta sqrt(k M)``.
  It goes slack instead of pushing.
- **rope drag** (``rope_drag``): aerodynamic drag of the straight rope, normal
  to it, with the wind at the ABM and the rope's speed growing linearly from
  the winch to the ABM, lumped at the ABM with its moment about the winch
  (3-point Gauss-Legendre quadrature along the rope).
- **added mass** (``added_mass``): the cylinder's added mass ``rho pi r^2 l``
  (238 kg for the study's cylinder) joins the ABM's inertia (the unsteady
  fluid-acceleration force is not modelled).
- **spin drive** (``spin_drive``): first-order spin response with an
  acceleration limit and a hardware speed limit.

Faults act through three inputs held per step: a cap on the winch force, a
factor on the spin drive's command (0 = failed drive) and a snag force along
the rope at the ABM (not seen by the winch's load cell).

With every effect off and no fault, ``TruthPlant`` is ``Plant``: the same RK4
graph on the same model terms (the tests check the trajectories are equal bit for
bit, open loop and in the closed loop).

Augmented state ``X = [x, z, vx, vz, F_m, w_cyl, v_d, L_u]`` (m, m, m/s, m/s,
N, rad/s, m/s, m). States of a switched-off effect stay constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np

from magnus_mpc.model import Model, model_terms
from magnus_mpc.packed import PackedFunction
from magnus_mpc.params import Limits, check_range, check_types, displaced_air_mass
from sim.plant import Event, PlantConfig

__all__ = [
    "MIN_ROPE_LENGTH_M",
    "TRUTH_OUTPUTS",
    "TRUTH_STATES",
    "RopeParams",
    "SpinDriveParams",
    "TruthConfig",
    "TruthPlant",
    "WinchDriveParams",
]

TRUTH_STATES: tuple[str, ...] = ("x", "z", "vx", "vz", "F_m", "w_cyl", "v_d", "L_u")
#: Outputs at the end of each step, in order. Units: N, m/s, m, N, rad/s, m/s, m, W, 1, N, N.
#: ``F_winch`` is the rope tension at the winch (what the load cell reads), ``v_r`` the
#: geometric rope speed ``d l_r / dt``, ``v_d`` the drum's rope speed (the encoder's),
#: ``L_paid`` the rope paid out (= ``l_r`` for a rigid rope), ``P_winch = F_winch v_d``,
#: ``F_r_abm`` the ABM-side rope-force magnitude (the rope-strength limit's),
#: ``F_motor`` the force the motor applies (set-point response, or the hardware speed limit's).
TRUTH_OUTPUTS: tuple[str, ...] = (
    "F_winch", "v_r", "l_r", "F_r_abm", "w_cyl", "v_d", "L_paid", "P_winch", "Omega",
    "F_motor", "F_rope_abm",
)
#: Distance to the winch below which the run ends (``winch_contact``): the rope
#: direction and the model degenerate at the winch, m.
MIN_ROPE_LENGTH_M: float = 2.0
_Y_F_R_ABM = TRUTH_OUTPUTS.index("F_r_abm")
_Y_L_R = TRUTH_OUTPUTS.index("l_r")
_GL3 = ((0.5 - math.sqrt(15.0) / 10.0, 5.0 / 18.0), (0.5, 8.0 / 18.0),
        (0.5 + math.sqrt(15.0) / 10.0, 5.0 / 18.0))


@dataclass(frozen=True)
class WinchDriveParams:
    """Winch drive and drum.

    Attributes
    ----------
    F_max_N : float
        Motor force rating at the rope, N. Default 55 kN: 10 % above the rope strength,
        so that the rope limit, not the motor, binds in normal operation.
    bandwidth_rad_s : float
        First-order bandwidth of the force loop, rad/s. Default 30 rad/s (~5 Hz): a torque-
        controlled drive is faster, the drum and gearbox slow the force at the rope.
    rate_N_s : float
        Force rate limit, N/s. Default 100 kN/s (full force in about half a second).
    m_drum_kg : float
        Equivalent mass of drum + gearbox + motor at the rope ``J / r^2``, kg. Default 400 kg
        (a 1 m drum with ~100 kg m^2 reflected inertia).
    v_hw_min_m_s, v_hw_max_m_s : float
        Hardware drum-speed limits, m/s, beyond the operating -6 / +4 m/s. Defaults -7.5 / 5.5.
    hold_time_s : float
        Time constant of the speed limiter: the drum's acceleration toward a hardware limit
        is capped at ``(v_lim - v) / hold_time_s``, s. Default 0.05 s (five plant steps at
        100 Hz; a drive's speed loop is faster, the integration step is the bound). At
        1.5 m/s from a limit (the operating limits) that cap is 30 m/s^2.
    """

    F_max_N: float = 55_000.0
    bandwidth_rad_s: float = 30.0
    rate_N_s: float = 100_000.0
    m_drum_kg: float = 400.0
    v_hw_min_m_s: float = -7.5
    v_hw_max_m_s: float = 5.5
    hold_time_s: float = 0.05

    def __post_init__(self) -> None:
        o = "WinchDriveParams"
        check_types(self)
        check_range(o, "F_max_N", self.F_max_N, 0.0, 1e7, lo_open=True)
        check_range(o, "bandwidth_rad_s", self.bandwidth_rad_s, 0.0, 1e3, lo_open=True)
        check_range(o, "rate_N_s", self.rate_N_s, 0.0, 1e9, lo_open=True)
        check_range(o, "m_drum_kg", self.m_drum_kg, 0.0, 1e5, lo_open=True)
        check_range(o, "v_hw_min_m_s", self.v_hw_min_m_s, -100.0, 0.0, hi_open=True)
        check_range(o, "v_hw_max_m_s", self.v_hw_max_m_s, 0.0, 100.0, lo_open=True)
        check_range(o, "hold_time_s", self.hold_time_s, 0.001, 10.0)


@dataclass(frozen=True)
class SpinDriveParams:
    """Cylinder spin drive.

    Attributes
    ----------
    tau_s : float
        Time constant of the first-order spin response, s. Default 0.3 s.
    accel_max_rad_s2 : float
        Spin acceleration limit, rad/s^2. Default 5 rad/s^2: the 21 m cylinder needs
        ~6 s to change between the reel-out (~30 rad/s) and reel-in spins.
    w_max_rad_s : float
        Hardware spin-speed limit, rad/s. Default 50 rad/s (~480 rpm, Omega = 7 at
        12.5 m/s relative wind).
    """

    tau_s: float = 0.3
    accel_max_rad_s2: float = 5.0
    w_max_rad_s: float = 50.0

    def __post_init__(self) -> None:
        o = "SpinDriveParams"
        check_types(self)
        check_range(o, "tau_s", self.tau_s, 0.0, 100.0, lo_open=True)
        check_range(o, "accel_max_rad_s2", self.accel_max_rad_s2, 0.0, 1e4, lo_open=True)
        check_range(o, "w_max_rad_s", self.w_max_rad_s, 0.0, 1e4, lo_open=True)


@dataclass(frozen=True)
class RopeParams:
    """Rope elasticity and aerodynamic drag.

    Attributes
    ----------
    EA_N : float
        Axial stiffness ``E A``, N. Default 10 MN (a ~20 mm high-modulus polyethylene rope:
        ~60 GPa on ~170 mm^2 of fibre).
    damping_ratio : float
        Damping ratio of the rope-ABM mode, dimensionless (``c = 2 zeta sqrt(k M)``).
        Default 0.1.
    diameter_m : float
        Rope diameter for its drag, m. Default 0.02 m.
    cd : float
        Drag coefficient of the rope in cross-flow, dimensionless. Default 1.0 (cylinder).
    """

    EA_N: float = 10e6
    damping_ratio: float = 0.1
    diameter_m: float = 0.02
    cd: float = 1.0

    def __post_init__(self) -> None:
        o = "RopeParams"
        check_types(self)
        check_range(o, "EA_N", self.EA_N, 0.0, 1e10, lo_open=True)
        check_range(o, "damping_ratio", self.damping_ratio, 0.0, 10.0, lo_open=True)
        check_range(o, "diameter_m", self.diameter_m, 0.0, 1.0)
        check_range(o, "cd", self.cd, 0.0, 5.0)


@dataclass(frozen=True)
class TruthConfig:
    """Which effects the truth plant adds to the model, and their parameters.

    Attributes
    ----------
    winch_drive, drum_inertia, rope_elasticity, rope_drag, added_mass, spin_drive : bool
        Switches of the effects (see the module docstring). All ``False`` = the model.
    winch, spin, rope : parameter dataclasses
        Parameters of the effects.
    plant : PlantConfig
        Integration rate and rope-break settings (shared with ``Plant``).
    """

    winch_drive: bool = True
    drum_inertia: bool = True
    rope_elasticity: bool = True
    rope_drag: bool = True
    added_mass: bool = True
    spin_drive: bool = True
    winch: WinchDriveParams = field(default_factory=WinchDriveParams)
    spin: SpinDriveParams = field(default_factory=SpinDriveParams)
    rope: RopeParams = field(default_factory=RopeParams)
    plant: PlantConfig = field(default_factory=PlantConfig)

    SWITCHES = ("winch_drive", "drum_inertia", "rope_elasticity", "rope_drag", "added_mass",
                "spin_drive")

    def __post_init__(self) -> None:
        check_types(self)
        for name in self.SWITCHES:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TruthConfig.{name} must be true or false, "
                                 f"got {getattr(self, name)!r}")

    @classmethod
    def model_only(cls, plant: PlantConfig | None = None) -> TruthConfig:
        """Every effect off: the plant is the model."""
        return cls(**{k: False for k in cls.SWITCHES},
                   plant=plant if plant is not None else PlantConfig())

    @classmethod
    def from_dict(cls, data: dict) -> TruthConfig:
        """Build from a mapping (switches + ``winch``/``spin``/``rope``/``plant`` tables).

        An unknown key is an error naming it.
        """
        subs = {"winch": WinchDriveParams, "spin": SpinDriveParams, "rope": RopeParams,
                "plant": PlantConfig}
        known = set(cls.SWITCHES) | set(subs)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"plant: unknown key(s) {', '.join(unknown)}; allowed keys: "
                             f"{', '.join(sorted(known))}")
        kw: dict = {k: v for k, v in data.items() if k in cls.SWITCHES}
        for k, sub in subs.items():
            if k in data:
                if not isinstance(data[k], dict):
                    raise ValueError(f"plant.{k} must be a table")
                allowed = {f.name for f in fields(sub)}
                bad = sorted(set(data[k]) - allowed)
                if bad:
                    raise ValueError(f"plant.{k}: unknown key(s) {', '.join(bad)}; allowed "
                                     f"keys: {', '.join(sorted(allowed))}")
                check_types(sub, data[k])  # PlantConfig checks no types itself
                kw[k] = sub(**data[k])
        return cls(**kw)


def _build_step(model: Model, cfg: TruthConfig) -> ca.Function:
    """One RK4 step of the augmented dynamics plus the outputs at the step's end."""
    X = ca.SX.sym("X", 8)
    u = ca.SX.sym("u", 2)  # [F_cmd N, w_cmd rad/s]
    wind = ca.SX.sym("wind", 2)
    p = ca.SX.sym("p", 6)
    q = ca.SX.sym("q", 3)  # [force cap N, spin factor, snag force N]
    dt = ca.SX.sym("dt")
    wp, sp, rp = cfg.winch, cfg.spin, cfg.rope
    m_abm, rho = p[0], p[4]
    m_added = displaced_air_mass(p)

    def rhs(Xs: ca.SX) -> tuple[ca.SX, dict]:
        x4 = Xs[0:4]
        F_m, w_s, v_d, L_u = Xs[4], Xs[5], Xs[6], Xs[7]
        cap, spin_k, snag = q[0], q[1], q[2]
        zero = 0 * Xs[0]
        # spin drive
        if cfg.spin_drive:
            w_tgt = ca.fmin(ca.fmax(spin_k * u[1], -sp.w_max_rad_s), sp.w_max_rad_s)
            dw = ca.fmin(ca.fmax((w_tgt - w_s) / sp.tau_s, -sp.accel_max_rad_s2),
                         sp.accel_max_rad_s2)
            w_eff = w_s
        else:
            dw = zero
            w_eff = spin_k * u[1]
        # winch drive
        px, pz, vx, vz = x4[0], x4[1], x4[2], x4[3]
        l_r = ca.sqrt(px**2 + pz**2)
        v_r = (px * vx + pz * vz) / l_r
        v_drum = v_d if (cfg.rope_elasticity and cfg.drum_inertia) else v_r
        if cfg.winch_drive:
            F_tgt = ca.fmin(ca.fmax(u[0], 0.0), ca.fmin(cap, wp.F_max_N))
            dF = ca.fmin(ca.fmax(wp.bandwidth_rad_s * (F_tgt - F_m), -wp.rate_N_s),
                         wp.rate_N_s)
            lim = ca.fmin(cap, wp.F_max_N)
            F_mot = ca.fmin(ca.fmax(F_m, -lim), lim)
        else:
            dF = zero
            lim = cap
            F_mot = ca.fmin(ca.fmax(u[0], 0.0), cap)
        M = m_abm + m_added if cfg.added_mass else m_abm
        # extra forces on the ABM besides the model's (rope drag)
        ex = ey = zero
        if cfg.rope_drag:
            ux_, uz_ = px / l_r, pz / l_r
            for xi, wgt in _GL3:
                rvx, rvz = wind[0] - xi * vx, wind[1] - xi * vz
                vn = -uz_ * rvx + ux_ * rvz  # normal component (normal = (-uz, ux))
                f = 0.5 * rho * rp.cd * rp.diameter_m * l_r * vn * ca.fabs(vn)
                ex += wgt * xi * f * (-uz_)
                ey += wgt * xi * f * ux_
        # rope tension at the winch and drum dynamics. The drive's speed limiter caps the
        # drum's acceleration toward each hardware limit at (v_lim - v) / hold_time, with
        # whatever force (within the rating) that takes: F_zero - M_eff (v_lim - v) /
        # hold_time, F_zero being the force of zero drum acceleration and M_eff the inertia
        # the drive moves. The speed approaches a limit exponentially and cannot chatter
        # (a switch at the limit would, inside the RK4 stages).
        vmax, vmin = wp.v_hw_max_m_s, wp.v_hw_min_m_s

        def hold(F: ca.SX, F_zero: ca.SX, M_eff: ca.SX, v: ca.SX) -> ca.SX:
            if not cfg.winch_drive:
                return F
            th = wp.hold_time_s
            F = ca.fmax(F, F_zero - M_eff * (vmax - v) / th)
            F = ca.fmin(F, F_zero - M_eff * (vmin - v) / th)
            return ca.fmin(ca.fmax(F, -lim), lim)

        if cfg.rope_elasticity:
            k = rp.EA_N / ca.fmax(L_u, 1.0)
            c = 2.0 * rp.damping_ratio * ca.sqrt(k * M)
            if cfg.drum_inertia:
                T = ca.fmax(k * (l_r - L_u) + c * (v_r - v_d), 0.0)
                F_mot = hold(F_mot, T, wp.m_drum_kg, v_d)
                dv = (T - F_mot) / wp.m_drum_kg
                dL = v_d
            else:
                if cfg.winch_drive:  # v_d <= vmax and v_d >= vmin, v_d algebraic below
                    F_mot = ca.fmax(F_mot, k * (l_r - L_u) + c * (v_r - vmax))
                    F_mot = ca.fmin(F_mot, k * (l_r - L_u) + c * (v_r - vmin))
                    F_mot = ca.fmin(ca.fmax(F_mot, -lim), lim)
                T = ca.fmax(F_mot, 0.0)
                vd_alg = v_r + (k * (l_r - L_u) - F_mot) / c
                dv = zero
                dL = vd_alg
                v_drum = vd_alg
        else:
            dv = zero
            dL = zero
            if cfg.drum_inertia or cfg.winch_drive:
                # rigid rope, the model's forces affine in F_rw: dv_r/dt = centr + (e.F0 - T)/M
                t0 = model_terms(x4, ca.vertcat(snag, w_eff), wind, p, smooth=False)
                F0x, F0z = t0["F_net_x"] + ex, t0["F_net_z"] + ey
                eF0 = (px * F0x + pz * F0z) / l_r
                centr = (vx**2 + vz**2 - v_r**2) / l_r
                md = wp.m_drum_kg if cfg.drum_inertia else 0.0
                F_mot = hold(F_mot, M * centr + eF0, M + md, v_r)
            if cfg.drum_inertia:
                # T = F_mot + m_d dv_r/dt (the drum rides on the rope)
                T = ca.fmax((F_mot + md * (centr + eF0 / M)) / (1.0 + md / M), 0.0)
            else:
                T = F_mot
        tm = model_terms(x4, ca.vertcat(T + snag, w_eff), wind, p, smooth=False)
        if cfg.added_mass or cfg.rope_drag:
            acc = ca.vertcat((tm["F_net_x"] + ex) / M, (tm["F_net_z"] + ey) / M)
            xd4 = ca.vertcat(vx, vz, acc)
        else:
            xd4 = tm["xdot"]
        Xd = ca.vertcat(xd4, dF, dw, dv, dL)
        out = {"T": T, "v_r": v_r, "l_r": l_r, "F_r_abm": tm["F_r_abm"], "w": w_eff,
               "v_d": v_drum, "L": L_u if cfg.rope_elasticity else l_r,
               "Omega": tm["Omega"], "F_mot": F_mot, "F_rope": T + snag}
        return Xd, out

    k1, _ = rhs(X)
    k2, _ = rhs(X + dt / 2 * k1)
    k3, _ = rhs(X + dt / 2 * k2)
    k4, _ = rhs(X + dt * k3)
    Xn = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    _, o = rhs(Xn)
    y = ca.vertcat(o["T"], o["v_r"], o["l_r"], o["F_r_abm"], o["w"], o["v_d"], o["L"],
                   o["T"] * o["v_d"], o["Omega"], o["F_mot"], o["F_rope"])
    return ca.Function("truth_rk4", [X, u, wind, p, q, dt], [Xn, y],
                       ["X", "u", "wind", "p", "q", "dt"], ["X_next", "y"])


class TruthPlant:
    """The full truth plant with the same shell as ``Plant``.

    Parameters
    ----------
    model
        The machine's model (default ``Model()``); the exact spin sign is used.
    limits
        Operating limits; the rope strength ``F_r_max`` decides overload and rope break.
    config
        Effects, their parameters and the integration settings.

    Attributes
    ----------
    x : numpy.ndarray
        ABM state ``[x, z, vx, vz]`` (m, m, m/s, m/s), a view of the augmented state.
    X : numpy.ndarray
        Augmented state, ordered as ``TRUTH_STATES``.
    y : numpy.ndarray
        Outputs at the current state, ordered as ``TRUTH_OUTPUTS``.
    t : float
        Time, s.
    force_cap_N, spin_factor, snag_force_N : float
        Fault inputs (set by ``sim.faults``): winch force cap (N, ``inf`` = none), factor on
        the spin command (1 = healthy, 0 = failed drive), snag force along the rope at
        the ABM (N).
    """

    def __init__(self, model: Model | None = None, limits: Limits | None = None,
                 config: TruthConfig | None = None) -> None:
        self.model = model if model is not None else Model()
        self.limits = limits if limits is not None else Limits()
        self.config = config if config is not None else TruthConfig()
        self.dt = 1.0 / self.config.plant.rate_hz
        self._f = _build_step(self.model, self.config)
        self._p = self.model.params.vector()
        # packed variant for the shell: one input [X, u, wind, q, dt] and one output
        # [X_next, y] (no per-step conversions: ~2 us per step instead of ~60 us), compiled
        # to C when a compiler works (half the time of CasADi's evaluator, and less
        # slowed by a controller's use of the caches between plant steps), else
        # evaluated by CasADi on the same buffers (``PackedFunction``)
        zs = ca.SX.sym("z", 16)
        Xn, y = self._f(zs[0:8], zs[8:10], zs[10:12], ca.DM(self._p), zs[12:15], zs[15])
        self._packed = PackedFunction(ca.Function("truth_step_packed", [zs],
                                                  [ca.vertcat(Xn, y)]))
        self._idx = {k: i for i, k in enumerate(TRUTH_OUTPUTS)}
        self.reset(np.array([40.0, 40.0, 0.0, 0.0]))

    def transition(self, X: np.ndarray, u: np.ndarray, wind: np.ndarray,
                   q: np.ndarray = (math.inf, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """Pure RK4 transition of the augmented state: ``(X_next, y_next)`` (no events).

        ``q = [force cap N, spin factor, snag force N]`` are the fault inputs.
        """
        Xn, y = self._f(X, u, wind, self._p, np.asarray(q, dtype=float), self.dt)
        return Xn.full().ravel(), y.full().ravel()

    def _eval(self, X: np.ndarray, u0: float, u1: float, w0: float, w1: float,
              dt: float) -> np.ndarray:
        """The packed step on ``X``, command ``(u0, u1)``, wind ``(w0, w1)`` and the fault
        inputs: a new array ``[X_next, y]``."""
        z = self._packed.inputs()[0][:, 0]  # the input vector itself (a copy has its own)
        z[0:8] = X
        z[8] = u0
        z[9] = u1
        z[10] = w0
        z[11] = w1
        z[12] = self.force_cap_N
        z[13] = self.spin_factor
        z[14] = self.snag_force_N
        z[15] = dt
        return self._packed.evaluate().copy()

    @property
    def x(self) -> np.ndarray:
        """ABM state ``[x, z, vx, vz]`` (m, m, m/s, m/s)."""
        return self.X[:4]

    def output(self, name: str) -> float:
        """One output by name (see ``TRUTH_OUTPUTS`` for units)."""
        return float(self.y[self._idx[name]])

    def reset(self, x0: np.ndarray, t0: float = 0.0, u0: np.ndarray | None = None,
              wind0: np.ndarray | tuple[float, float] = (10.0, 0.0)) -> None:
        """Set the state and time (s).

        ``x0`` is the ABM state (4: m, m, m/s, m/s) or the augmented state (8). With a
        4-vector the actuators start at ``u0 = [F_rw N, w_cyl rad/s]`` (default zero force
        and spin), the drum at the ABM's rope speed and the rope stretched to carry ``u0[0]``.
        ``wind0`` (m/s) only serves the outputs ``y`` at the reset state (speed ratio).
        """
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape not in ((4,), (8,)) or not np.all(np.isfinite(x0)):
            raise ValueError(f"TruthPlant.reset: x0 must be 4 or 8 finite numbers, got {x0!r}")
        if x0[1] <= 0.0:
            raise ValueError(f"TruthPlant.reset: x0 altitude z = {x0[1]!r} m must be > 0")
        if x0.shape == (8,):
            X = x0.copy()
        else:
            u0a = np.zeros(2) if u0 is None else np.asarray(u0, dtype=float).reshape(2)
            l_r = float(np.hypot(x0[0], x0[1]))
            v_r = float((x0[0] * x0[2] + x0[1] * x0[3]) / l_r)
            F0 = max(float(u0a[0]), 0.0)
            L_u = l_r
            if self.config.rope_elasticity and F0 > 0.0:
                L_u = l_r / (1.0 + F0 / self.config.rope.EA_N)  # k = EA / L_u
            X = np.array([*x0, F0, float(u0a[1]), v_r, L_u])
        self.X = X
        self.t = float(t0)
        self.terminated = False
        self.force_cap_N = math.inf
        self.spin_factor = 1.0
        self.snag_force_N = 0.0
        self._neg_force_active = False
        self._overload_active = False
        w0 = np.asarray(wind0, dtype=float)
        self.y = self._eval(X, X[4], X[5], w0[0], w0[1], 0.0)[8:]

    def step(self, u_cmd: np.ndarray, wind: np.ndarray) -> list[Event]:
        """Advance one step ``dt`` with the command ``[F_rw N, w_cyl rad/s]`` and wind (m/s).

        The wind is held over the step (the caller samples it at the ABM's position).
        Events: ``negative_force_request`` (once per episode), ``rope_overload`` (ABM-side
        force above ``F_r_max``, once per episode), ``rope_break`` (above
        ``overload_factor * F_r_max``, terminal), ``ground_contact`` (terminal),
        ``winch_contact`` (ABM within ``MIN_ROPE_LENGTH_M`` of the winch, terminal),
        ``integration_failure`` (terminal).
        """
        if self.terminated:
            raise RuntimeError("TruthPlant.step called after the run terminated; call reset()")
        u0, u1, w0, w1 = u_cmd[0], u_cmd[1], wind[0], wind[1]
        if not (math.isfinite(u0 + u1) and math.isfinite(w0 + w1)):
            raise ValueError(f"TruthPlant.step: non-finite input u={u_cmd!r} or wind={wind!r}")
        events: list[Event] = []
        if u0 < 0.0:
            if not self._neg_force_active:
                events.append(Event(self.t, "negative_force_request",
                                    f"rope force {u0:.1f} N requested; clipped to 0"))
            self._neg_force_active = True
        else:
            self._neg_force_active = False
        out = self._eval(self.X, u0, u1, w0, w1, self.dt)
        # the checks read Python floats (NumPy scalars cost more to compare and add)
        v = out.tolist()
        self.t += self.dt
        if not math.isfinite(sum(v[:8])):
            self.terminated = True
            events.append(Event(self.t, "integration_failure", "non-finite state", True))
            return events
        self.X = out[:8]
        self.y = out[8:]
        F_r = v[8 + _Y_F_R_ABM]
        F_r_max = self.limits.F_r_max
        over = F_r > F_r_max
        if over and not self._overload_active:
            events.append(Event.rope_overload(self.t, F_r, F_r_max))
        self._overload_active = over
        pc = self.config.plant
        if pc.terminate_on_overload and F_r > pc.overload_factor * F_r_max:
            self.terminated = True
            events.append(Event(self.t, "rope_break",
                                f"ABM-side rope force {F_r:.0f} N broke the rope", True))
            return events
        if v[1] <= 0.0:
            self.terminated = True
            events.append(Event(self.t, "ground_contact",
                                f"altitude {v[1]:.2f} m at x = {v[0]:.1f} m", True))
        elif v[8 + _Y_L_R] < MIN_ROPE_LENGTH_M:
            self.terminated = True
            events.append(Event(self.t, "winch_contact",
                                f"ABM reeled in to {v[8 + _Y_L_R]:.2f} m from the winch", True))
        return events
