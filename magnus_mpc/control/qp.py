"""The MPC's QP: a fixed sparsity pattern in scaled variables, filled each solve.

What the QP holds (dynamics, cost, soft constraints, back-offs) is described in
``magnus_mpc.control.mpc``. ``TrackingQP`` builds the pattern once (every block entry
stored, zero or not), the compiled stage maps of the model that linearize it (RK4 over
each stage, Jacobians by CasADi's AD), and the OSQP solver; ``solve`` writes one step's
values and bounds in place and runs OSQP warm-started.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import casadi as ca
import control
import numpy as np
import osqp
import scipy.sparse as sp

from magnus_mpc.control.tracking import ReferenceTable
from magnus_mpc.integrators import rk4_function
from magnus_mpc.model import Model, model_terms
from magnus_mpc.packed import PackedFunction
from magnus_mpc.params import Limits
from magnus_mpc.site import WindProfile

if TYPE_CHECKING:
    from magnus_mpc.control.mpc import MPCConfig

__all__ = ["TrackingQP"]

# scales of the QP variables: x [m, m, m/s, m/s], u [N, rad/s]
_SX = np.array([10.0, 10.0, 1.0, 1.0])
_SU = np.array([1.0e4, 5.0])
# soft constraint types, their row scales (SI units) and sense (+1 upper, -1 lower)
_SOFT = ("z_min", "v_r_max", "v_r_min", "F_r_max", "omega_max", "l_r_max")
_SOFT_SCALE = np.array([10.0, 1.0, 1.0, 1.0e4, 1.0, 10.0])
_SOFT_SENSE = np.array([-1, 1, -1, 1, 1, 1])
# which linearized output each soft type uses: g = [z, v_r, F_r_abm, Omega, l_r]
_SOFT_G = np.array([0, 1, 1, 2, 3, 4])
_SOFT_USES_U = np.array([False, False, False, True, True, False])
#: Per-stage blocks of the stage function's outputs, (rows, columns): x_next, A, B, g, Gx, Gu.
_STAGE_BLOCKS = ((4, 1), (4, 4), (4, 2), (5, 1), (5, 4), (5, 2))
#: OSQP's infinity, and the largest magnitude of a finite bound passed to it (scaled units)
_OSQP_INF = 1e30
_BOUND_MAX = 1e20


def _clip(v: float, lo: float, hi: float) -> float:
    """One entry of ``np.clip`` on arrays (a NaN passes through), without its call
    overhead."""
    v = v if (v > lo or v != v) else lo
    return v if (v < hi or v != v) else hi


def _stage_function(model: Model, dt: float, substeps: int, n: int) -> PackedFunction:
    """Compiled map over ``n`` points: (x, u, wind, p) -> x_next, A, B, g, Gx, Gu.

    The stage's Jacobians chain those of its RK4 substeps (``A = A_n ... A_1``,
    ``B = sum A_n ... A_(i+1) B_i``), so the generated code calls one small
    substep function instead of differentiating one long expression (which
    would take the C compiler minutes).
    """
    f = model.dynamics(smooth=True)
    one = rk4_function(f, "mpc_rk4", 1)
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    w = ca.SX.sym("w", 2)
    p = ca.SX.sym("p", 6)
    h = dt / substeps
    xn = one(x, u, w, p, h)
    sub = ca.Function("mpc_sub", [x, u, w, p],
                      [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)])
    t = model_terms(x, u, w, p, smooth=True, eps=model.spin_sign_eps)
    g = ca.vertcat(x[1], t["v_r"], t["F_r_abm"], t["Omega"], t["l_r"])
    cons = ca.Function("mpc_cons", [x, u, w, p], [g, ca.jacobian(g, x), ca.jacobian(g, u)])
    X = ca.MX.sym("x", 4)
    U = ca.MX.sym("u", 2)
    W = ca.MX.sym("w", 2)
    Pp = ca.MX.sym("p", 6)
    xi, A, B = X, ca.MX.eye(4), ca.MX.zeros(4, 2)
    for _ in range(substeps):
        xi, Ai, Bi = sub(xi, U, W, Pp)
        A = ca.mtimes(Ai, A)
        B = ca.mtimes(Ai, B) + Bi
    G, GX, GU = cons(X, U, W, Pp)
    fun = ca.Function("mpc_stage", [X, U, W, Pp], [xi, A, B, G, GX, GU])
    return PackedFunction(fun.map(n))


class TrackingQP:
    """The MPC's QP, its stage maps and its OSQP solver (see the module doc).

    Parameters
    ----------
    model
        The controller's model (its smooth spin sign).
    limits
        The operating limits the QP's constraints are built on.
    config
        ``magnus_mpc.control.mpc.MPCConfig``: horizon, stages, weights, back-offs, OSQP
        settings.
    """

    def __init__(self, model: Model, limits: Limits, config: MPCConfig) -> None:
        self.model, self.limits, self.config = model, limits, config
        c = config
        self._p = model.params.vector()
        #: Stage lengths (s) and the stage edges from the solve's time (s).
        self.dts = c.stage_dts
        self.edges = np.concatenate([[0.0], np.cumsum(self.dts)])
        self.N = len(self.dts)
        self._nf = c.n_fine
        self._nc = self.N - c.n_fine
        sub_f = max(1, math.ceil(c.dt_fine / 0.05 - 1e-9))
        sub_c = max(1, math.ceil(c.dt_coarse / 0.05 - 1e-9))
        self._fine = _stage_function(model, c.dt_fine, sub_f, self._nf)
        self._coarse = _stage_function(model, c.dt_coarse, sub_c, self._nc + 1)
        self._pn_f = np.tile(self._p[:, None], (1, self._nf))
        self._pn_c = np.tile(self._p[:, None], (1, self._nc + 1))
        self._build_qp()

    def _stage_index(self, o: int, k: Any, i: Any, j: Any) -> np.ndarray:
        """Position in ``stage_outputs``'s vector of entry ``(i, j)`` of block ``o`` of
        ``_STAGE_BLOCKS`` at stage point ``k`` (0..N; arrays broadcast)."""
        k = np.asarray(k)
        fine = k < self._nf
        n = np.where(fine, self._nf, self._nc + 1)  # points of the map holding stage k
        kk = np.where(fine, k, k - self._nf)
        base = np.where(fine, 0, self._fine.n_out)
        r, cols = _STAGE_BLOCKS[o]
        off = sum(a * b for a, b in _STAGE_BLOCKS[:o])
        # a mapped output holds its points' blocks side by side, column-major
        return base + n * off + np.asarray(i) + r * (kk * cols + np.asarray(j))

    def stage_outputs(self, xs: np.ndarray, us: np.ndarray, ws: np.ndarray) -> np.ndarray:
        """The fine and the coarse stage maps evaluated at the N+1 points ``xs``, ``us``
        (the last point only for its constraints) in the wind ``ws`` ((N+1, 2), or one
        wind (2,) for all); their outputs concatenated (see ``_stage_index``)."""
        nf = self._nf
        fine, coarse = self._fine, self._coarse
        X, U, W, P = fine.inputs()  # every input written: pickling rebuilds the buffers
        X[...] = xs[:nf].T
        U[...] = us[:nf].T
        P[...] = self._pn_f
        Xc, Uc, Wc, Pc = coarse.inputs()
        Xc[...] = xs[nf:].T
        Uc[...] = us[nf:].T
        Pc[...] = self._pn_c
        if ws.ndim == 1:
            W[...] = ws[:, None]
            Wc[...] = ws[:, None]
        else:
            W[...] = ws[:nf].T
            Wc[...] = ws[nf:].T
        return np.concatenate([fine.evaluate(), coarse.evaluate()])

    def linearize(self, xs: np.ndarray, us: np.ndarray, ws: np.ndarray) -> tuple[np.ndarray,
                                                                             ...]:
        """Stage data at N+1 points (the last only for its constraints): ``x_next``,
        ``A``, ``B``, ``g``, ``Gx``, ``Gu`` stacked over the points."""
        flat = self.stage_outputs(xs, us, ws)
        return tuple(flat[ix] if ix.ndim == 2 else flat[ix].transpose(0, 2, 1)
                     for ix in self._ix_blocks)

    def _build_qp(self) -> None:
        """Fixed sparsity pattern: every block entry stored, updated in place each solve."""
        N = self.N
        nx, nu, ns = 4 * N, 2 * N, len(_SOFT)
        self.n = n = nx + nu + ns  #: QP variables
        ix = lambda k: 4 * (k - 1)  # noqa: E731  (x_k, k = 1..N)
        iu = lambda k: nx + 2 * k  # noqa: E731  (u_k, k = 0..N-1)
        isl = lambda j: nx + nu + j  # noqa: E731
        rows: list[int] = []
        cols: list[int] = []
        tags: list[tuple[str, Any]] = []  # ("c", index into const_vals) or (block, key)
        const_vals: list[float] = []

        def put(row: int, col: int, kind: str, key: Any) -> None:
            rows.append(row)
            cols.append(col)
            tags.append((kind, key))

        def const(row: int, col: int, value: float) -> None:
            put(row, col, "c", len(const_vals))
            const_vals.append(value)

        r = 0
        # dynamics: x_{k+1} - A_k x_k - B_k u_k = c_k
        for k in range(N):
            for i in range(4):
                const(r + i, ix(k + 1) + i, 1.0)
            if k >= 1:
                for i in range(4):
                    for j in range(4):
                        put(r + i, ix(k) + j, "A", (k, i, j))
            for i in range(4):
                for j in range(2):
                    put(r + i, iu(k) + j, "B", (k, i, j))
            r += 4
        # input bounds
        self._row_ubox = r
        for k in range(N):
            for j in range(2):
                const(r, iu(k) + j, 1.0)
                r += 1
        # input rates: u_k - u_{k-1}
        self._row_rate = r
        for k in range(N):
            for j in range(2):
                const(r, iu(k) + j, 1.0)
                if k >= 1:
                    const(r, iu(k - 1) + j, -1.0)
                r += 1
        # soft constraints: u-dependent ones from stage 0, state-only ones from stage
        # ``first_state_stage`` (the guard covers the first fraction of a second), stage N
        # x-only
        c = self.config
        self._soft_rows: list[tuple[int, int, int]] = []  # (row, stage, type)
        for k in range(N + 1):
            for j in range(len(_SOFT)):
                if k < c.first_state_stage and not _SOFT_USES_U[j]:
                    continue
                if k == N and _SOFT_USES_U[j]:
                    continue
                if k >= 1:
                    for m in range(4):
                        put(r, ix(k) + m, "Gx", (len(self._soft_rows), m))
                if _SOFT_USES_U[j]:
                    for m in range(2):
                        put(r, iu(k) + m, "Gu", (len(self._soft_rows), m))
                const(r, isl(j), -float(_SOFT_SENSE[j]))
                self._soft_rows.append((r, k, j))
                r += 1
        # slack bounds
        self._row_slack = r
        for j in range(ns):
            const(r, isl(j), 1.0)
            r += 1
        self._m = r
        nnz = len(rows)
        ids = np.arange(1, nnz + 1, dtype=float)
        A = sp.csc_matrix((ids, (np.array(rows), np.array(cols))), shape=(r, n))
        if A.nnz != nnz:
            raise RuntimeError("MPC QP pattern has duplicate entries")
        self._perm = (A.data - 1).astype(int)  # csc position -> coo entry
        self._A_pattern = A
        # coo-ordered value vector, with index arrays for each block kind
        self._coo_vals = np.zeros(nnz)
        kinds = {"c": [], "A": [], "B": [], "Gx": [], "Gu": []}
        for e, (kind, key) in enumerate(tags):
            kinds[kind].append((e, key))
        for e, key in kinds["c"]:
            self._coo_vals[e] = const_vals[key]
        self._eA = np.array([e for e, _ in kinds["A"]], dtype=int)
        self._kA = np.array([key for _, key in kinds["A"]], dtype=int).reshape(-1, 3)
        self._eB = np.array([e for e, _ in kinds["B"]], dtype=int)
        self._kB = np.array([key for _, key in kinds["B"]], dtype=int).reshape(-1, 3)
        self._eGx = np.array([e for e, _ in kinds["Gx"]], dtype=int)
        self._kGx = np.array([key for _, key in kinds["Gx"]], dtype=int).reshape(-1, 2)
        self._eGu = np.array([e for e, _ in kinds["Gu"]], dtype=int)
        self._kGu = np.array([key for _, key in kinds["Gu"]], dtype=int).reshape(-1, 2)
        soft = np.array(self._soft_rows, dtype=int).reshape(-1, 3)
        self._soft_row_idx, self._soft_stage, self._soft_type = soft[:, 0], soft[:, 1], soft[:, 2]
        # Hessian pattern (upper triangle): x blocks dense 4x4 (terminal changes), u tridiagonal
        c = self.config
        dts = self.dts
        qd = np.array([c.q_position, c.q_position, c.q_velocity, c.q_velocity])
        rdg = np.array([c.r_force, c.r_spin])
        rdd = np.array([c.rd_force, c.rd_spin])
        Pr, Pc, Pv = [], [], []
        self._P_term_entries = []
        for k in range(1, N + 1):
            for i in range(4):
                for j in range(i, 4):
                    Pr.append(ix(k) + i)
                    Pc.append(ix(k) + j)
                    val = 2 * qd[i] * dts[k] if (i == j and k < N) else 0.0
                    if k == N:
                        self._P_term_entries.append((len(Pv), i, j))
                    Pv.append(val)
        for k in range(N):
            for j in range(2):
                d = 2 * rdg[j] * dts[k] + 2 * rdd[j] / dts[k]
                if k + 1 < N:
                    d += 2 * rdd[j] / dts[k + 1]
                Pr.append(iu(k) + j)
                Pc.append(iu(k) + j)
                Pv.append(d)
                if k + 1 < N:
                    Pr.append(iu(k) + j)
                    Pc.append(iu(k + 1) + j)
                    Pv.append(-2 * rdd[j] / dts[k + 1])
        for j in range(ns):
            Pr.append(isl(j))
            Pc.append(isl(j))
            Pv.append(2 * c.slack_quadratic)
        ids = np.arange(1, len(Pv) + 1, dtype=float)
        P = sp.csc_matrix((ids, (np.array(Pr), np.array(Pc))), shape=(n, n))
        self._Pperm = (P.data - 1).astype(int)
        self._P_coo = np.array(Pv)
        self._P_pattern = P
        self._qd, self._rdg, self._rdd = qd, rdg, rdd
        # bounds that never change
        self._l = np.zeros(self._m)
        self._u = np.zeros(self._m)
        lim = self.limits
        w_max = self.w_max = min(lim.w_cyl_max, c.spin_bound)
        F_hi = lim.F_rw_max if math.isfinite(lim.F_rw_max) else 2.0 * lim.F_r_max
        lo_u = np.array([lim.F_rw_min, -w_max]) / _SU
        hi_u = np.array([F_hi, w_max]) / _SU
        self._u_lo, self._u_hi = lo_u * _SU, hi_u * _SU
        rb = slice(self._row_ubox, self._row_ubox + 2 * N)
        self._l[rb] = np.tile(lo_u, N)
        self._u[rb] = np.tile(hi_u, N)
        rate = np.array([c.F_rate_max, c.plan_spin_rate_max]) / _SU
        self._rate_step = np.outer(dts, rate).ravel()
        #: Spin change the rate limit allows by the end of each stage, scaled.
        self._spin_reach = np.cumsum(self._rate_step[1::2])
        rr = slice(self._row_rate + 2, self._row_rate + 2 * N)
        self._l[rr] = -self._rate_step[2:]
        self._u[rr] = self._rate_step[2:]
        self._l[self._row_slack:] = 0.0
        self._u[self._row_slack:] = c.slack_max
        # soft-constraint limits (tightened), SI units, per type
        self._soft_lim = np.array([lim.z_min + c.backoff_z, lim.v_r_max - c.backoff_v_r,
                                   lim.v_r_min + c.backoff_v_r, lim.F_r_max - c.backoff_F_r,
                                   lim.omega_max - c.backoff_omega, lim.l_r_max - c.backoff_l_r])
        A0 = self._A_pattern.copy()
        A0.data = self._coo_vals[self._perm]
        P0 = self._P_pattern.copy()
        P0.data = self._P_coo[self._Pperm]
        #: What every OSQP setup is given (``setup_solver``).
        self._setup_data = (P0, A0, self._l.copy(), self._u.copy())
        self._build_maps()

    def _build_maps(self) -> None:
        """Index maps and constant factors that let ``solve`` fill the QP's data with a few
        whole-array operations (each entry computed as the per-block formulas would)."""
        N = self.N
        si = self._stage_index
        k1, k2, k3 = np.ogrid[:N + 1, :4, :5]  # point, column, row
        ar = np.arange(N + 1)[:, None]
        #: positions of x_next, A, B, g, Gx, Gu stacked over the N + 1 points; the matrices
        #: [k, j, i]: gathered column-major per point (as the maps hold them) and then seen
        #: as [k, i, j], since NumPy's reductions (einsum, matmul) sum in an order that
        #: follows the layout
        self._ix_blocks = (si(0, ar, np.arange(4), 0), si(1, k1, k3[..., :4], k2),
                           si(2, k1, k3[..., :4], k2[:, :2]), si(3, ar, np.arange(5), 0),
                           si(4, k1, k3, k2), si(5, k1, k3, k2[:, :2]))
        self._ix_xn = self._ix_blocks[0][:N]
        self._ix_A = self._ix_blocks[1][:N]
        self._ix_B = self._ix_blocks[2][:N]
        # pattern entries: -(A[k, i, j] / Sx[i]) * Sx[j], -(B[k, i, j] / Sx[i]) * Su[j]
        kA, kB = self._kA, self._kB
        sx_inv = 1.0 / _SX
        self._sx_inv = sx_inv
        fA = si(1, kA[:, 0], kA[:, 1], kA[:, 2])
        fB = si(2, kB[:, 0], kB[:, 1], kB[:, 2])
        # soft rows: their stage, linearized output, row scale and sense
        st, ty = self._soft_stage, self._soft_type
        grow = _SOFT_G[ty]
        rs = self._soft_rs = _SOFT_SCALE[ty]
        kx, ku = self._kGx, self._kGu
        fGx = si(4, st[kx[:, 0]], grow[kx[:, 0]], kx[:, 1])
        fGu = si(5, st[ku[:, 0]], grow[ku[:, 0]], ku[:, 1])
        # the A and B entries in one gather, the Gx and Gu entries in another, written
        # straight into the CSC-ordered values OSQP takes (the position of coo entry e is
        # csc_of[e]): _A_csc[_e_dyn] = -(f[_f_dyn] * _s1_dyn * _s2_dyn) and
        # _A_csc[_e_soft] = f[_f_soft] * _s_soft / _rs_soft, entry by entry the per-block
        # formulas
        csc_of = np.empty_like(self._perm)
        csc_of[self._perm] = np.arange(self._perm.size)
        self._e_dyn = csc_of[np.concatenate([self._eA, self._eB])]
        self._f_dyn = np.concatenate([fA, fB])
        self._s1_dyn = np.concatenate([sx_inv[kA[:, 1]], sx_inv[kB[:, 1]]])
        self._s2_dyn = np.concatenate([_SX[kA[:, 2]], _SU[kB[:, 2]]])
        self._e_soft = csc_of[np.concatenate([self._eGx, self._eGu])]
        self._f_soft = np.concatenate([fGx, fGu])
        self._s_soft = np.concatenate([_SX[kx[:, 1]], _SU[ku[:, 1]]])
        self._rs_soft = np.concatenate([rs[kx[:, 0]], rs[ku[:, 0]]])
        #: A's values in CSC order (the constant entries set once, the rest each solve).
        self._A_csc = self._coo_vals[self._perm]
        self._f_g = si(3, st, grow, 0)
        self._f_GxS = si(4, st[:, None], grow[:, None], np.arange(4))
        uses_u = _SOFT_USES_U[ty]
        self._soft_u = np.flatnonzero(uses_u)
        self._soft_st_u = st[uses_u]
        self._f_GuS = si(5, st[uses_u][:, None], grow[uses_u][:, None], np.arange(2))
        self._soft_0 = np.flatnonzero(st == 0)
        self._f_Gx0 = si(4, 0, grow[st == 0][:, None], np.arange(4))
        sense = _SOFT_SENSE[ty]
        rows = self._soft_row_idx
        self._soft_lo_sel, self._soft_hi_sel = np.flatnonzero(sense < 0), np.flatnonzero(sense > 0)
        self._soft_lo_rows, self._soft_hi_rows = (rows[self._soft_lo_sel],
                                                  rows[self._soft_hi_sel])
        # the soft rows' other side never changes (the solver's setup saw zeros there)
        self._l[self._soft_hi_rows] = -np.inf
        self._u[self._soft_lo_rows] = np.inf
        # the economic term: g's v_r at stages 0..N-1, Gx's v_r row at stages 1..N-1
        self._f_vr = si(3, np.arange(N), 1, 0)
        self._f_Gx_vr = si(4, np.arange(1, N)[:, None], 1, np.arange(4))
        # cost: constant factors and the slack part
        c, dts = self.config, self.dts
        wx = np.concatenate([dts[1:], [0.0]])  # x_k is weighted by stage k; x_N by P_N
        self._q_x = -2 * self._qd[None, :] * wx[:, None]
        self._q_u = -2 * self._rdg[None, :] * dts[:, None]
        self._q_du = -2 * self._rdd / dts[0]
        self._q = np.zeros(self.n)
        self._q[6 * N:] = c.slack_linear
        te = np.array(self._P_term_entries, dtype=int).reshape(-1, 3)
        self._eP, self._iP, self._jP = te[:, 0], te[:, 1], te[:, 2]
        self._ijP = 4 * self._iP + self._jP  # the same entries of P_N flattened
        #: P's values in CSC order, its terminal entries (``_eP``) at ``_eP_csc``.
        P_csc_of = np.empty_like(self._Pperm)
        P_csc_of[self._Pperm] = np.arange(self._Pperm.size)
        self._eP_csc = P_csc_of[self._eP]
        self._P_csc = self._P_coo[self._Pperm]
        # acceptance of an answer: its inputs within the bounds, with a tolerance
        tol = 1e-3 * np.abs(self._u_hi - self._u_lo) + 1.0
        self.u_ok_lo, self.u_ok_hi = self._u_lo - tol, self._u_hi + tol
        self._lo_osqp = np.empty(self._m)
        self._hi_osqp = np.empty(self._m)

    def setup_solver(self) -> None:
        """A fresh OSQP solver on the QP's fixed pattern: no rho adapted and no iterate kept
        from an earlier run (``MPCController.reset`` calls it, so a run does not depend on
        the last).

        Every setup sees the data the first one saw (``solve`` later writes the pattern's
        values and the bounds in place, and OSQP scales the problem by its setup data).
        """
        c = self.config
        P0, A0, l0, u0 = self._setup_data
        self._solver = osqp.OSQP()
        self._solver.setup(P0, np.zeros(self.n), A0, l0.copy(), u0.copy(), verbose=False,
                           warm_starting=True, polishing=False, adaptive_rho=True,
                           max_iter=c.max_iter, eps_abs=c.eps_abs, eps_rel=c.eps_rel,
                           check_termination=5,
                           **({"time_limit": c.time_limit_s} if c.time_limit_s > 0 else {}))

    def cold_start(self) -> None:
        """Zero OSQP's iterate (primal and dual): the next solve starts from nothing, not
        from the last answer (a restart after another law flew meanwhile)."""
        self._solver.warm_start(x=np.zeros(self.n), y=np.zeros(self._m))

    def periodic_riccati(self, table: ReferenceTable, profile: WindProfile
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Terminal cost matrices along ``table``'s cycle (scaled state) in the mean wind
        ``profile``, periodic Riccati recursion."""
        c = self.config
        dt = c.dt_coarse
        T = table.T
        M = max(round(T / dt), 4)
        taus = np.arange(M) * (T / M)
        xs, us = table.at(taus)
        w0 = profile.velocity(xs[:, 1])
        fn = _stage_function(self.model, T / M, max(1, math.ceil(T / M / 0.05)), M)
        flat = fn(xs.T, us.T, w0.T, np.tile(self._p[:, None], (1, M)))
        _, A, B, _, _, _ = fn.split(flat)
        A = A.reshape(4, M, 4).transpose(1, 0, 2)
        B = B.reshape(4, M, 2).transpose(1, 0, 2)
        Sx, Su = np.diag(_SX), np.diag(_SU)
        As = np.linalg.inv(Sx) @ A @ Sx
        Bs = np.linalg.inv(Sx) @ B @ Su
        Q = np.diag(self._qd) * dt
        R = np.diag(self._rdg) * dt
        try:
            P = np.asarray(control.dare(As[0], Bs[0], Q, R)[0])
        except Exception:  # a frozen point of a periodic orbit need not be stabilizable
            P = Q.copy()
        Ps = np.zeros((M, 4, 4))
        for _sweep in range(20):
            P_old = P.copy()
            for j in range(M - 1, -1, -1):
                a, b = As[j], Bs[j]
                S = R + b.T @ P @ b
                K = np.linalg.solve(S, b.T @ P @ a)
                P = Q + a.T @ P @ (a - b @ K)
                P = 0.5 * (P + P.T)
                Ps[j] = P
            if np.linalg.norm(P - P_old) <= 1e-6 * np.linalg.norm(P):
                break
        return taus, Ps

    def solve(self, x0: np.ndarray, xl: np.ndarray, ul: np.ndarray, ws: np.ndarray,
              xr: np.ndarray, ur: np.ndarray, u_prev: np.ndarray, spin_floor: float | None,
              sigma: float, w_econ: float, PN: np.ndarray, z_warm: np.ndarray | None
              ) -> tuple[Any, np.ndarray] | None:
        """Fill the QP for one solve and run OSQP: its info and primal solution, or
        ``None`` (nothing solved) where the data are unusable (``_update_qp``).

        ``x0`` is the estimate (SI), ``xl``, ``ul`` the linearization point and ``xr``,
        ``ur`` the reference at the N + 1 stage edges, ``ws`` the wind along ``xl``
        (``stage_outputs``), ``u_prev`` the input last applied (N, rad/s: the rate rows
        start from it), ``spin_floor`` the lowest spin allowed now (rad/s) or ``None``,
        ``sigma`` the estimated turbulence (m/s: the guard's margins), ``w_econ`` the
        economic weight in force, ``PN`` the terminal cost (scaled state) and ``z_warm``
        the warm start (``shift`` of the last answer) or ``None``.
        """
        c, N = self.config, self.N
        f = self.stage_outputs(xl, ul, ws)
        # affine term: x_{k+1} = A x_k + B u_k + c_k  at the linearization point
        A = f[self._ix_A].transpose(0, 2, 1)
        cvec = f[self._ix_xn] - np.einsum("kij,kj->ki", A, xl[:N]) - np.einsum(
            "kij,kj->ki", f[self._ix_B].transpose(0, 2, 1), ul[:N])
        # the pattern's entries in scaled variables (soft rows: per row scale)
        A_csc = self._A_csc
        A_csc[self._e_dyn] = -(f[self._f_dyn] * self._s1_dyn * self._s2_dyn)
        A_csc[self._e_soft] = f[self._f_soft] * self._s_soft / self._rs_soft
        # bounds
        lo, hi = self._l, self._u
        Sx_inv = self._sx_inv
        dyn = cvec * Sx_inv
        dyn[0] += A[0] * Sx_inv[:, None] * _SX @ (x0 / _SX)
        lo[:4 * N] = hi[:4 * N] = dyn.ravel()
        # keeps the rate rows feasible
        up = np.array([_clip(float(u_prev[0]), self._u_lo[0], self._u_hi[0]),
                       _clip(float(u_prev[1]), self._u_lo[1], self._u_hi[1])]) / _SU
        lo[self._row_rate:self._row_rate + 2] = up - self._rate_step[:2]
        hi[self._row_rate:self._row_rate + 2] = up + self._rate_step[:2]
        if spin_floor is not None:  # the spin floor near the ground, reachable at the rate limit
            floor = spin_floor / _SU[1]
            lo[self._row_ubox + 1:self._row_ubox + 2 * N:2] = np.minimum(
                floor, up[1] + self._spin_reach)
        # soft constraint constants: g(xl, ul) - Gx xl - Gu ul ; stage 0 has x0 fixed
        st = self._soft_stage
        const = f[self._f_g] - np.einsum("ij,ij->i", f[self._f_GxS], xl[st])
        iu = self._soft_u
        const[iu] -= np.einsum("ij,ij->i", f[self._f_GuS], ul[self._soft_st_u])
        const[self._soft_0] += np.einsum("ij,j->i", f[self._f_Gx0], x0)
        soft_lim = self._soft_lim.copy()
        # the guard's turbulence margins, known to the plan (else it counts on force or
        # speed the guard will deny)
        soft_lim[3] -= c.force_margin_per_sigma * sigma
        soft_lim[1] -= c.guard_margin_per_sigma * sigma
        soft_lim[2] += c.guard_margin_per_sigma * sigma
        bound = (soft_lim[self._soft_type] - const) / self._soft_rs
        lo[self._soft_lo_rows] = bound[self._soft_lo_sel]  # the other side is +-inf
        hi[self._soft_hi_rows] = bound[self._soft_hi_sel]
        # cost
        q = self._q  # the slacks' part never changes, the rest is set below
        dts = self.dts
        xrs = xr[1:] / _SX
        np.multiply(self._q_x, xrs, out=q[:4 * N].reshape(N, 4))  # (views of q)
        np.multiply(self._q_u, ur[:N] / _SU, out=q[4 * N:4 * N + 2 * N].reshape(N, 2))
        q[4 * N:4 * N + 2] += self._q_du * up
        P_csc = self._P_csc
        P_csc[self._eP_csc] = 2 * PN.take(self._ijP)
        q[4 * N - 4:4 * N] = -2 * PN @ xrs[-1]
        if w_econ > 0:
            # -w_econ * dt * (F v_r) / 1e5, linearized at the linearization point
            if c.econ_reel_out_only:  # only where the reference reels out (-0.0 elsewhere,
                # as -(0.0) * dts gave); the two-term dot product written out
                xq = xr[:N]
                vr_ref = (xq[:, 0] * xq[:, 2] + xq[:, 1] * xq[:, 3]) / np.hypot(xq[:, 0],
                                                                                xq[:, 1])
                wdt = np.where(vr_ref > 0.0, -w_econ, -0.0) * dts
            else:
                wdt = -w_econ * dts
            if c.econ_state_gradient:
                q[:4 * (N - 1)] += (wdt[1:N, None] * ul[1:N, 0, None] * f[self._f_Gx_vr] * _SX
                                    / 1e5).ravel()
            q[4 * N:4 * N + 2 * N:2] += wdt * f[self._f_vr] * _SU[0] / 1e5
        if not self._update_qp(q, lo, hi, A_csc, P_csc):
            return None
        if z_warm is not None:
            self._solver.warm_start(x=z_warm)
        return self._osqp_solve()

    def _osqp_solve(self) -> tuple[Any, np.ndarray | None]:
        """Run OSQP on the loaded data; its info (``status``, ``status_val``, ``iter``,
        ``prim_res``, ...) and its primal solution (a new array). The binding itself: the
        wrapper's ``solve`` copies every info field into a new namespace each call."""
        core = self._solver._solver
        core.solve()
        return core.info, core.solution.x

    def _update_qp(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, A_data: np.ndarray,
                   P_data: np.ndarray) -> bool:
        """Load the step's data into OSQP; False (nothing solved) if any of it is unusable.

        A lower bound of +inf or beyond ``_BOUND_MAX``, or an upper bound of -inf or below
        ``-_BOUND_MAX``, is unusable too: clipped to OSQP's infinity it would break
        ``l <= u``, and OSQP would refuse the update with an error printed to the console.
        A NaN bound fails ``lo <= hi``.
        """
        # finite sums: finite data (one reduction each; a sum that overflows leaves it to
        # the entrywise test)
        add = np.add.reduce
        finite = (math.isfinite(add(q)) and math.isfinite(add(A_data))
                  and math.isfinite(add(P_data))) or (
            np.isfinite(q).all() and np.isfinite(A_data).all() and np.isfinite(P_data).all())
        if not (finite and (lo <= hi).all() and lo.max() < _BOUND_MAX
                and hi.min() > -_BOUND_MAX):
            return False
        core = self._solver._solver  # the binding returns OSQP's exit codes
        if core.update_data_vec(q=q, l=np.maximum(lo, -_OSQP_INF, out=self._lo_osqp),
                                u=np.minimum(hi, _OSQP_INF, out=self._hi_osqp)) != 0:
            return False
        return core.update_data_mat(P_x=P_data, P_i=None, A_x=A_data, A_i=None) == 0

    def shift(self, z: np.ndarray) -> np.ndarray:
        """Warm start for the next solve: the plan advanced by one fine stage (its last
        stage repeated)."""
        N = self.N
        out = np.empty_like(z)
        out[:4 * N - 4] = z[4:4 * N]
        out[4 * N - 4:4 * N] = z[4 * N - 4:4 * N]
        out[4 * N:6 * N - 2] = z[4 * N + 2:6 * N]
        out[6 * N - 2:] = z[6 * N - 2:]
        return out
