"""Multi-phase direct collocation of a ``Formulation`` (Radau points, CasADi SX, IPOPT).

Decision variables, per phase ``p`` with ``N`` intervals of equal length ``T_p / N``:

- the augmented state ``s = [x, z, vx, vz, F_rw, w_cyl]`` at each interval
  start and at each collocation point (the controls are states, so they are
  continuous by construction and their rates are well defined);
- the control rates ``r = [dF_rw/dt, dw_cyl/dt]`` (N/s, rad/s^2), piecewise
  constant per interval: the penalized quantities;
- the phase duration ``T_p`` (s).

Every variable is scaled (``STATE_SCALE``, ``RATE_SCALE``, ``TIME_SCALE``);
constraints are scaled by the same factors. The dynamics come from
``Model.terms(..., smooth=True)``; the wind from ``WindProfile.velocity``.
Limits (spec section 5) hold at every interval start and collocation point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from magnus_mpc.cycle.formulations import Formulation
from magnus_mpc.model import Model

__all__ = ["RATE_SCALE", "STATE_SCALE", "TIME_SCALE", "Trajectory", "Transcription"]

#: Scale of the augmented state [x, z, vx, vz, F_rw, w_cyl] (m, m, m/s, m/s, N, rad/s).
STATE_SCALE = np.array([100.0, 100.0, 10.0, 10.0, 1e4, 10.0])
#: Scale of the control rates [dF_rw/dt, dw_cyl/dt] (N/s, rad/s^2).
RATE_SCALE = np.array([1e3, 1.0])
#: Scale of the phase durations, s.
TIME_SCALE = 10.0
#: Scale of the objective, W (average power) or J per 100 s (energy).
OBJ_SCALE = 1e5


@dataclass
class Trajectory:
    """A discretized trajectory in physical units (what the NLP vector means).

    Attributes
    ----------
    durations : (n_phases,) array, s
    s_nodes : list of (N+1, 6) arrays, augmented state at interval boundaries, per phase
    s_coll : list of (N, d, 6) arrays, augmented state at collocation points, per phase
    rates : list of (N, 2) arrays, control rates (N/s, rad/s^2), per phase
    """

    durations: np.ndarray
    s_nodes: list[np.ndarray]
    s_coll: list[np.ndarray]
    rates: list[np.ndarray]


class Transcription:
    """The NLP of one formulation on one mesh.

    Parameters
    ----------
    formulation
        The problem.
    model
        The machine's model (its smooth variant is used).

    The NLP has one parameter, ``penalty_factor`` (1 = the formulation's
    penalty), which the homotopy stages of ``solve.py`` vary.
    """

    def __init__(self, formulation: Formulation, model: Model) -> None:
        self.f = formulation
        self.model = model
        self.N = formulation.intervals_per_phase
        self.d = formulation.degree
        tau = np.array([0.0, *ca.collocation_points(self.d, "radau")])
        self.tau = tau
        C = np.zeros((self.d + 1, self.d + 1))
        D = np.zeros(self.d + 1)
        B = np.zeros(self.d + 1)
        for j in range(self.d + 1):
            coeff = np.poly1d([1.0])
            for r in range(self.d + 1):
                if r != j:
                    coeff *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
            D[j] = coeff(1.0)
            dcoeff = np.polyder(coeff)
            for r in range(self.d + 1):
                C[j, r] = dcoeff(tau[r])
            B[j] = np.polyint(coeff)(1.0)
        self.C, self.D, self.B = C, D, B
        self._build()

    # ------------------------------------------------------------------------------------
    def _interval_function(self) -> ca.Function:
        """SX Function of one interval: residuals, quadratures and path values."""
        f = self.f
        d = self.d
        lim = f.limits
        s0 = ca.SX.sym("s0", 6)
        sc = ca.SX.sym("sc", 6, d)
        r = ca.SX.sym("r", 2)
        h = ca.SX.sym("h")
        pts = [s0] + [sc[:, j] for j in range(d)]
        res = []
        energy = 0
        path = []
        for j in range(d + 1):
            sj = pts[j]
            wind = f.wind.velocity(sj[1])
            t = self.model.terms(sj[0:4], sj[4:6], wind, smooth=True)
            if j > 0:
                xp = sum(self.C[k, j] * pts[k] for k in range(d + 1))
                fj = ca.vertcat(t["xdot"], r)
                res.append((h * fj - xp) / STATE_SCALE)
                energy = energy + h * self.B[j] * t["P"]
            lr2 = sj[0] ** 2 + sj[1] ** 2
            path.append(ca.vertcat(
                t["v_r"],                                  # m/s, in [v_r_min, v_r_max]
                t["F_r_abm"] ** 2 / lim.F_r_max**2,        # <= 1
                t["Omega"],                                # <= omega_max
                lr2 / lim.l_r_max**2,                      # <= 1
            ))
        rate_cost = h * (f.penalty.force_rate_weight * r[0] ** 2
                         + f.penalty.spin_rate_weight * r[1] ** 2)
        s_end = sum(self.D[k] * pts[k] for k in range(d + 1))
        return ca.Function(
            "interval", [s0, sc, r, h],
            [ca.vertcat(*res), energy, rate_cost, ca.vertcat(*path), s_end],
            ["s0", "sc", "r", "h"], ["res", "energy", "rate_cost", "path", "s_end"],
        )

    def _build(self) -> None:
        f = self.f
        lim = f.limits
        N, d = self.N, self.d
        F = self._interval_function()
        w: list[Any] = []
        lbw: list[float] = []
        ubw: list[float] = []
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        self._layout: list[dict[str, Any]] = []

        count = [0]

        def var(name: str, n: int, lo: np.ndarray, hi: np.ndarray, scale: np.ndarray) -> Any:
            v = ca.SX.sym(name, n)
            start = count[0]
            count[0] += n
            w.append(v)
            lbw.extend((np.asarray(lo, float) / scale).tolist())
            ubw.extend((np.asarray(hi, float) / scale).tolist())
            return v * scale, start

        w_max = lim.w_cyl_max if math.isfinite(lim.w_cyl_max) else 200.0
        f_max = min(lim.F_rw_max, 2.0 * lim.F_r_max)
        energy = 0
        rate_cost = 0
        total_T = 0
        first_state = None
        prev_end = None
        for ip, ph in enumerate(f.phases):
            lay: dict[str, Any] = {"nodes": [], "coll": [], "rates": []}
            T, lay["T"] = var(f"T{ip}", 1, [ph.min_duration_s], [ph.max_duration_s],
                              np.array([TIME_SCALE]))
            total_T = total_T + T
            h = T / N
            vz_lo = 0.0 if ph.vz_sign > 0 else -50.0
            vz_hi = 0.0 if ph.vz_sign < 0 else 50.0
            s_lo = np.array([-lim.l_r_max, lim.z_min, -50.0, vz_lo, lim.F_rw_min, -w_max])
            s_hi = np.array([lim.l_r_max, lim.l_r_max, 50.0, vz_hi, f_max, w_max])
            s_k, idx = var(f"s{ip}_0", 6, s_lo, s_hi, STATE_SCALE)
            lay["nodes"].append(idx)
            if prev_end is not None:  # continuity of state and controls across phases
                g.append((s_k - prev_end) / STATE_SCALE)
                lbg.extend([0.0] * 6)
                ubg.extend([0.0] * 6)
            else:
                first_state = s_k
            for k in range(N):
                r_max = (1e6 * RATE_SCALE if f.rate_limits is None
                         else np.asarray(f.rate_limits, float))
                r_k, idx = var(f"r{ip}_{k}", 2, -r_max, r_max, RATE_SCALE)
                lay["rates"].append(idx)
                sc_cols = []
                idxs = []
                for j in range(d):
                    v, idx = var(f"s{ip}_{k}_{j}", 6, s_lo, s_hi, STATE_SCALE)
                    sc_cols.append(v)
                    idxs.append(idx)
                lay["coll"].append(idxs)
                sc = ca.horzcat(*sc_cols)
                out = F(s_k, sc, r_k, h)
                g.append(out[0])
                lbg.extend([0.0] * (6 * d))
                ubg.extend([0.0] * (6 * d))
                energy = energy + out[1]
                rate_cost = rate_cost + out[2]
                npt = d + 1 if k == 0 else d  # interval start counted once
                path = out[3] if k == 0 else out[3][4:]
                g.append(path)
                for _ in range(npt):
                    lbg.extend([lim.v_r_min, -ca.inf, -ca.inf, -ca.inf])
                    ubg.extend([lim.v_r_max, 1.0, lim.omega_max, 1.0])
                s_next, idx = var(f"s{ip}_{k + 1}", 6, s_lo, s_hi, STATE_SCALE)
                lay["nodes"].append(idx)
                g.append((s_next - out[4]) / STATE_SCALE)
                lbg.extend([0.0] * 6)
                ubg.extend([0.0] * 6)
                s_k = s_next
            prev_end = s_k
            self._layout.append(lay)
        last_state = prev_end
        # boundary conditions
        if f.periodic_state:
            g.append((last_state[0:4] - first_state[0:4]) / STATE_SCALE[0:4])
            lbg.extend([0.0] * 4)
            ubg.extend([0.0] * 4)
        if f.periodic_controls:
            g.append((last_state[4:6] - first_state[4:6]) / STATE_SCALE[4:6])
            lbg.extend([0.0] * 2)
            ubg.extend([0.0] * 2)
        if f.boundary_position is not None:
            g.append((first_state[0:2] - ca.DM(f.boundary_position)) / STATE_SCALE[0:2])
            lbg.extend([0.0] * 2)
            ubg.extend([0.0] * 2)
            if not f.periodic_state:
                g.append((last_state[0:2] - ca.DM(f.boundary_position)) / STATE_SCALE[0:2])
                lbg.extend([0.0] * 2)
                ubg.extend([0.0] * 2)
        if f.boundary_velocity is not None:
            g.append((first_state[2:4] - ca.DM(f.boundary_velocity)) / STATE_SCALE[2:4])
            lbg.extend([0.0] * 2)
            ubg.extend([0.0] * 2)
        if f.horizon_s is not None and f.n_phases > 1:
            g.append((total_T - f.horizon_s) / TIME_SCALE)
            lbg.append(0.0)
            ubg.append(0.0)
        # objective: maximize (energy - penalty) [/ t_f]; the penalty weight is a parameter
        pen = ca.SX.sym("penalty_factor")
        net = energy - pen * rate_cost
        if f.objective == "average_power":
            J = -net / total_T / OBJ_SCALE
        else:
            J = -net / (OBJ_SCALE * 100.0)
        self.w = ca.vertcat(*w)
        self.g = ca.vertcat(*g)
        self.J = J
        self.p = pen
        self.lbw = np.array(lbw)
        self.ubw = np.array(ubw)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        self.n_w = int(self.w.numel())
        self.metrics = ca.Function("metrics", [self.w], [energy, rate_cost, total_T])

    # ------------------------------------------------------------------------------------
    def _scales(self) -> np.ndarray:
        sc = np.empty(self.n_w)
        for lay in self._layout:
            sc[lay["T"]] = TIME_SCALE
            for idx in lay["nodes"]:
                sc[idx:idx + 6] = STATE_SCALE
            for idxs in lay["coll"]:
                for idx in idxs:
                    sc[idx:idx + 6] = STATE_SCALE
            for idx in lay["rates"]:
                sc[idx:idx + 2] = RATE_SCALE
        return sc

    def unpack(self, w_scaled: np.ndarray) -> Trajectory:
        """NLP vector (scaled) -> ``Trajectory`` in physical units."""
        w = np.asarray(w_scaled, float).ravel() * self._scales()
        durations, nodes, coll, rates = [], [], [], []
        for lay in self._layout:
            durations.append(w[lay["T"]])
            nodes.append(np.array([w[i:i + 6] for i in lay["nodes"]]))
            coll.append(np.array([[w[i:i + 6] for i in idxs] for idxs in lay["coll"]]))
            rates.append(np.array([w[i:i + 2] for i in lay["rates"]]))
        return Trajectory(np.array(durations), nodes, coll, rates)

    def pack(self, traj: Trajectory) -> np.ndarray:
        """``Trajectory`` in physical units -> scaled NLP vector (clipped into the bounds)."""
        w = np.empty(self.n_w)
        for ip, lay in enumerate(self._layout):
            w[lay["T"]] = traj.durations[ip]
            for k, i in enumerate(lay["nodes"]):
                w[i:i + 6] = traj.s_nodes[ip][k]
            for k, idxs in enumerate(lay["coll"]):
                for j, i in enumerate(idxs):
                    w[i:i + 6] = traj.s_coll[ip][k, j]
            for k, i in enumerate(lay["rates"]):
                w[i:i + 2] = traj.rates[ip][k]
        ws = w / self._scales()
        return np.clip(ws, self.lbw, self.ubw)

    def times(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense grid of a trajectory: ``(t, s, phase_index)`` over nodes and collocation points.

        Points are sorted in time; each phase boundary appears once (belonging
        to the later phase); the cycle's end point ``t_f`` is included (as the
        last phase).
        """
        ts, ss, ph = [], [], []
        t0 = 0.0
        for ip in range(len(traj.durations)):
            T = float(traj.durations[ip])
            h = T / self.N
            for k in range(self.N):
                ts.append(t0 + k * h)
                ss.append(traj.s_nodes[ip][k])
                ph.append(ip)
                for j in range(self.d - 1):  # last Radau point equals the next node
                    ts.append(t0 + (k + self.tau[j + 1]) * h)
                    ss.append(traj.s_coll[ip][k, j])
                    ph.append(ip)
            t0 += T
        ts.append(t0)
        ss.append(traj.s_nodes[-1][-1])
        ph.append(len(traj.durations) - 1)
        return np.array(ts), np.array(ss), np.array(ph)

    def trajectory_from_dense(
        self, durations: np.ndarray, s_of_t: Any, rates_of_t: Any | None = None
    ) -> Trajectory:
        """Sample a guess: ``s_of_t(t) -> (6,)`` augmented state at absolute time ``t``, s.

        Rates default to finite differences of the sampled controls.
        """
        nodes, coll, rates = [], [], []
        t0 = 0.0
        for T in durations:
            h = T / self.N
            nd = np.array([s_of_t(t0 + k * h) for k in range(self.N + 1)])
            cl = np.array([[s_of_t(t0 + (k + self.tau[j + 1]) * h) for j in range(self.d)]
                           for k in range(self.N)])
            if rates_of_t is None:
                rt = (nd[1:, 4:6] - nd[:-1, 4:6]) / h
            else:
                rt = np.array([rates_of_t(t0 + (k + 0.5) * h) for k in range(self.N)])
            nodes.append(nd)
            coll.append(cl)
            rates.append(rt)
            t0 += T
        return Trajectory(np.asarray(durations, float), nodes, coll, rates)
