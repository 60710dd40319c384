"""``optimize(formulation, params) -> Cycle``: initialization, multi-start, homotopy, IPOPT.

No guess is needed from the caller. Each start is a generated closed loop
(``LoopGuess``: a smooth ascent and a descent bulging to one side, with
constant-per-phase controls); start 0 is a deterministic default scaled to the
formulation's limits and wind, the others are drawn from a seeded
``numpy.random.Generator``. Each start is solved through a homotopy on the
rate-penalty weight (``homotopy`` factors, the last one 1 = the full
problem), every stage warm-started from the previous one. Where the
formulation sets ``search_intervals_per_phase`` (formulation 4: 30), the
starts are solved on that coarse mesh and the best accepted one is refined on
the final mesh from a warm start (small initial barrier parameter), which
converges in a few dozen iterations where a cold start on the fine mesh can
creep for hundreds. The best accepted
start (by net objective) is returned. A saved ``Cycle`` can seed the solve
instead (``warm_start``), resampled onto the current mesh.

Every IPOPT return status maps to accepted or rejected (``STATUS_ACCEPTED``);
an accepted status must also pass a numeric check (finite values, constraint
violation below ``CONSTRAINT_TOL``). If no start is accepted, ``optimize``
raises ``CycleOptimizationError`` carrying the status and the best iterate,
unless ``best_effort=True`` (then the best iterate is returned as a Cycle whose
``accepted`` is False).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from magnus_mpc.cycle.formulations import Formulation, formulation
from magnus_mpc.cycle.reference import Cycle
from magnus_mpc.cycle.transcription import Trajectory, Transcription
from magnus_mpc.model import Model
from magnus_mpc.params import SystemParams
from magnus_mpc.site import WindProfile

__all__ = [
    "CONSTRAINT_TOL",
    "SPIN_SWEEP_RPM",
    "STATUS_ACCEPTED",
    "CycleOptimizationError",
    "LoopGuess",
    "SolverOptions",
    "check_feasible_inputs",
    "optimize",
    "spin_limit_sweep",
]

#: The study's spin-limit sweep, rpm.
SPIN_SWEEP_RPM: tuple[float, ...] = (25, 50, 75, 100, 125, 150, 175, 200)
#: IPOPT return statuses mapped to accepted; every other status is rejected.
STATUS_ACCEPTED: frozenset[str] = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
#: Largest scaled constraint violation an accepted solution may show.
CONSTRAINT_TOL = 1e-6


class CycleOptimizationError(RuntimeError):
    """No start converged to an accepted optimum.

    Attributes
    ----------
    status : str
        IPOPT's return status of the best start (or a description).
    best_iterate : Cycle or None
        The best iterate found (not an optimum), for inspection.
    """

    def __init__(self, status: str, best_iterate: Cycle | None, message: str = "") -> None:
        super().__init__(message or f"cycle optimization failed: IPOPT status {status}")
        self.status = status
        self.best_iterate = best_iterate


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings.

    Attributes
    ----------
    max_iter : int
        Iteration cap per stage.
    tol : float
        IPOPT's convergence tolerance (scaled problem).
    linear_solver : str
        IPOPT linear solver (``mumps`` ships with CasADi).
    max_wall_time_s : float
        Wall-time cap per stage, s.
    print_level : int
        IPOPT verbosity (0 = silent).
    warm_mu_init : float
        Initial barrier parameter for warm starts (a saved cycle, a mesh
        refinement, the next point of a sweep); small keeps the start's active set.
    """

    max_iter: int = 1500
    tol: float = 1e-8
    linear_solver: str = "mumps"
    max_wall_time_s: float = 300.0
    print_level: int = 0
    warm_mu_init: float = 1e-5

    def __post_init__(self) -> None:
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"SolverOptions.max_iter = {self.max_iter!r} must be an int >= 1")
        if not (self.tol > 0):
            raise ValueError(f"SolverOptions.tol = {self.tol!r} must be > 0")
        if not (self.max_wall_time_s > 0):
            raise ValueError(f"SolverOptions.max_wall_time_s = {self.max_wall_time_s!r} "
                             "must be > 0 s")

    def ipopt(self, warm: bool = False) -> dict[str, Any]:
        """Options dict for ``casadi.nlpsol`` (``warm``: settings for a warm start)."""
        extra: dict[str, Any] = {}
        if warm:
            extra = {"ipopt.mu_init": self.warm_mu_init, "ipopt.bound_push": 1e-8,
                     "ipopt.bound_frac": 1e-8, "ipopt.warm_start_init_point": "yes",
                     "ipopt.warm_start_bound_push": 1e-8,
                     "ipopt.warm_start_mult_bound_push": 1e-8}
        return extra | {
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.linear_solver": self.linear_solver,
            "ipopt.max_wall_time": self.max_wall_time_s,
            "ipopt.print_level": self.print_level,
            "ipopt.sb": "yes",
            "print_time": False,
        }


@dataclass(frozen=True)
class LoopGuess:
    """A generated closed loop used as an initial guess (SI units).

    The loop starts at ``anchor`` (its lowest point), rises by ``rise_m`` while
    drifting ``drift_m`` downwind, then descends back to the anchor along a
    path offset horizontally by ``bulge_m`` at mid-descent. Velocities vanish at
    the loop's ends. Controls are constant per phase.
    """

    anchor: tuple[float, float]
    rise_m: float
    drift_m: float
    bulge_m: float
    t_ascend_s: float
    t_descend_s: float
    F_ascend_N: float
    F_descend_N: float
    w_ascend: float
    w_descend: float
    n_loops: int = 1


def check_feasible_inputs(f: Formulation) -> None:
    """Raise ``ValueError`` for limits that no cycle can meet (known before solving)."""
    lim = f.limits
    if f.boundary_position is None and lim.z_min >= lim.l_r_max:
        raise ValueError(f"Limits.z_min = {lim.z_min!r} m is not below the rope length limit "
                         f"l_r_max = {lim.l_r_max!r} m: no position is reachable")
    if lim.w_cyl_max <= 0:
        raise ValueError(f"Limits.w_cyl_max = {lim.w_cyl_max!r} rad/s must be > 0")


# ----- guesses ----------------------------------------------------------------------------
def _segments(f: Formulation, g: LoopGuess) -> tuple[np.ndarray, list[tuple[str, float, float]]]:
    """Phase durations and the (kind, t_start, t_end) segments of the guess."""
    segs: list[tuple[str, float, float]] = []
    durations = []
    t0 = 0.0
    for ph in f.phases:
        if ph.vz_sign != 0:
            T = g.t_ascend_s if ph.vz_sign > 0 else g.t_descend_s
            if f.horizon_s is not None:
                # share the horizon among the phases in proportion to the guess
                tot = sum((g.t_ascend_s if p.vz_sign > 0 else g.t_descend_s) for p in f.phases)
                T = f.horizon_s * T / tot
            T = float(np.clip(T, ph.min_duration_s, ph.max_duration_s))
            segs.append(("A" if ph.vz_sign > 0 else "D", t0, t0 + T))
        else:
            T = f.horizon_s if (f.horizon_s is not None and f.n_phases == 1) else (
                g.n_loops * (g.t_ascend_s + g.t_descend_s))
            T = float(np.clip(T, ph.min_duration_s, ph.max_duration_s))
            per = T / g.n_loops
            fa = g.t_ascend_s / (g.t_ascend_s + g.t_descend_s)
            for i in range(g.n_loops):
                a = t0 + i * per
                segs.append(("A", a, a + fa * per))
                segs.append(("D", a + fa * per, a + per))
        durations.append(T)
        t0 += T
    return np.array(durations), segs


def _guess_state(g: LoopGuess, segs: list[tuple[str, float, float]]) -> Callable[[float],
                                                                                  np.ndarray]:
    ax, az = g.anchor

    def s_of_t(t: float) -> np.ndarray:
        i = next((i for i, seg in enumerate(segs) if t <= seg[2] + 1e-12), len(segs) - 1)
        kind, a, b = segs[i]
        T = b - a
        s = min(max((t - a) / T, 0.0), 1.0)
        c = (1.0 - math.cos(math.pi * s)) / 2.0
        cd = math.pi * math.sin(math.pi * s) / 2.0 / T
        if kind == "A":
            x = ax + g.drift_m * c
            z = az + g.rise_m * c
            vx, vz = g.drift_m * cd, g.rise_m * cd
            F, w = g.F_ascend_N, g.w_ascend
        else:
            x = ax + g.drift_m * (1 - c) + g.bulge_m * math.sin(math.pi * s)
            z = az + g.rise_m * (1 - c)
            vx = -g.drift_m * cd + g.bulge_m * math.pi * math.cos(math.pi * s) / T
            vz = -g.rise_m * cd
            F, w = g.F_descend_N, g.w_descend
        return np.array([x, z, vx, vz, F, w])

    return s_of_t


#: Loops per generated start when a free phase fills a fixed horizon (formulation 1).
LOOP_SCHEDULE: tuple[int, ...] = (3, 6, 2, 8, 4, 1, 5, 7)


def default_guess(
    f: Formulation, rng: np.random.Generator | None = None, start_index: int = 0
) -> LoopGuess:
    """The deterministic start (``rng`` None) or a random one drawn from ``rng``.

    Where one free phase fills a fixed horizon, start ``i`` makes
    ``LOOP_SCHEDULE[i % 8]`` loops, so a multi-start explores many-loop optima.
    """
    lim = f.limits
    v = f.wind.speed_m_s
    w_max = lim.w_cyl_max if math.isfinite(lim.w_cyl_max) else math.inf
    F_a = min(0.6 * lim.F_r_max * min(1.0, (v / 10.0) ** 2), 0.9 * lim.F_r_max)
    w_a = min(15.0 * v / 10.0, 0.8 * w_max)
    w_d = min(3.0 * v / 10.0, 0.5 * w_max)
    F_d = min(3000.0, 0.1 * lim.F_r_max)
    L = lim.l_r_max
    if f.boundary_position is None:
        if rng is None:
            xa, z0, zr, bulge, ta, td = 0.7 * L, 0.25 * L, 0.4 * L, 0.0, 60.0, 30.0
        else:
            xa = rng.uniform(0.35, 0.8) * L
            z0 = max(rng.uniform(0.08, 0.35) * L, lim.z_min + 5.0)
            top = math.sqrt(max((0.95 * L) ** 2 - xa**2, (z0 + 10.0) ** 2))
            zr = rng.uniform(0.4, 1.0) * (top - z0)
            bulge = rng.uniform(-0.1, 0.1) * L
            ta, td = rng.uniform(25.0, 80.0), rng.uniform(12.0, 45.0)
        return LoopGuess((xa, z0), zr, 0.0, bulge, ta, td, F_a, F_d, w_a, w_d)
    ax, az = f.boundary_position
    n_loops = 1
    if f.phases[0].vz_sign == 0:
        n_loops = LOOP_SCHEDULE[start_index % len(LOOP_SCHEDULE)]
    if rng is None:
        rise, drift, bulge = 0.25 * L, 0.25 * L, -0.05 * L
        ta, td = (40.0, 25.0) if f.horizon_s is None else (60.0, 40.0)
    else:
        rise = rng.uniform(0.05, 0.45) * L / n_loops ** 0.5
        drift = rng.uniform(0.0, 1.0) * rise
        bulge = rng.uniform(-0.1, 0.05) * L / n_loops ** 0.5
        ta, td = rng.uniform(5.0, 80.0), rng.uniform(4.0, 50.0)
    return LoopGuess((ax, az), rise, drift, bulge, ta, td, F_a, F_d, w_a, w_d, n_loops)


def guess_trajectory(tr: Transcription, g: LoopGuess) -> Trajectory:
    """Sample a ``LoopGuess`` on the transcription's mesh."""
    durations, segs = _segments(tr.f, g)
    return tr.trajectory_from_dense(durations, _guess_state(g, segs))


def trajectory_from_cycle(tr: Transcription, cycle: Cycle) -> Trajectory:
    """Resample a saved cycle onto the transcription's mesh (phases matched by position)."""
    if len(cycle.phase_durations_s) != tr.f.n_phases:
        raise ValueError(f"warm_start cycle has {len(cycle.phase_durations_s)} phases; the "
                         f"formulation has {tr.f.n_phases}")
    dur = np.array(cycle.phase_durations_s, float)
    for i, ph in enumerate(tr.f.phases):
        dur[i] = np.clip(dur[i], ph.min_duration_s, ph.max_duration_s)

    def s_of_t(t: float) -> np.ndarray:
        x, u = cycle.at(min(t, cycle.cycle_time_s * (1 - 1e-12)))
        return np.concatenate([x, u])

    return tr.trajectory_from_dense(dur, s_of_t)


# ----- solving ----------------------------------------------------------------------------
@dataclass
class _StartResult:
    index: int
    status: str
    accepted: bool
    iterations: int
    solve_time_s: float
    w: np.ndarray
    net: float
    pavg: float
    violation: float
    stages: list[str]
    timing: dict[str, float]


def _violation(tr: Transcription, gfun: Any, w: np.ndarray) -> float:
    gv = np.asarray(gfun(w)).ravel()
    v = np.maximum(tr.lbg - gv, 0.0) + np.maximum(gv - tr.ubg, 0.0)
    vb = np.maximum(tr.lbw - w, 0.0) + np.maximum(w - tr.ubw, 0.0)
    return float(max(v.max(initial=0.0), vb.max(initial=0.0)))


def _net_and_pavg(tr: Transcription, w: np.ndarray) -> tuple[float, float, float, float, float]:
    E, R, T = (float(v) for v in tr.metrics(w))
    return (E - R) / T, E / T, E, R, T


def optimize(
    formulation: Formulation,
    params: SystemParams | None = None,
    *,
    n_starts: int = 3,
    seed: int | np.random.Generator = 0,
    warm_start: Cycle | None = None,
    homotopy: tuple[float, ...] = (1.0,),
    best_effort: bool = False,
    options: SolverOptions | None = None,
    progress: Callable[[str], None] | None = None,
    spin_sign_eps: float | None = None,
) -> Cycle:
    """Optimize a periodic cycle.

    Parameters
    ----------
    formulation
        The problem (see ``formulations.formulation``).
    params
        Machine parameters (default: the study's).
    n_starts
        Number of starts (>= 1). With ``warm_start``, the warm start is the
        first and ``n_starts - 1`` generated starts follow.
    seed
        Seed or generator of the random starts (start 0 is deterministic).
    warm_start
        A previous ``Cycle`` (e.g. loaded from disk) to start from; it is the
        first start, generated starts follow only if ``n_starts > 1``.
    homotopy
        Rate-penalty factors of the stages of each start, ending with 1.0
        (e.g. ``(10.0, 1.0)``: a heavily smoothed problem first).
    best_effort
        Return the best iterate (``accepted`` False) instead of raising.
    options
        IPOPT settings.
    progress
        Called with one-line messages (start, stage, result).
    spin_sign_eps
        Width of the smooth spin sign, rad/s (default: the model's).

    Returns
    -------
    Cycle
        The best accepted solution.

    Raises
    ------
    ValueError
        Bad input or limits that cannot be met (before solving).
    CycleOptimizationError
        No start accepted (and not ``best_effort``).
    """
    if not isinstance(n_starts, int) or isinstance(n_starts, bool) or n_starts < 1:
        raise ValueError(f"optimize: n_starts = {n_starts!r} must be an integer >= 1")
    if not homotopy or homotopy[-1] != 1.0 or any(not (h >= 0) for h in homotopy):
        raise ValueError(f"optimize: homotopy = {homotopy!r} must be non-negative factors "
                         "ending with 1.0")
    check_feasible_inputs(formulation)
    params = params if params is not None else SystemParams()
    model = Model(params) if spin_sign_eps is None else Model(params, spin_sign_eps=spin_sign_eps)
    opts = options if options is not None else SolverOptions()
    say = progress if progress is not None else (lambda _m: None)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    # mesh homotopy: search on the coarse mesh, refine the best start on the final one
    coarse_n = formulation.search_intervals_per_phase
    coarse = coarse_n is not None and coarse_n < formulation.intervals_per_phase
    search_f = formulation.with_mesh(coarse_n) if coarse else formulation
    prob = _Problem(search_f, model, opts)
    fine = prob if not coarse else None

    def fine_problem() -> _Problem:
        nonlocal fine
        if fine is None:
            fine = _Problem(formulation, model, opts)
        return fine

    labels: list[str] = []
    results: list[_StartResult] = []   # every start, on the mesh it was solved on
    finals: list[_StartResult] = []    # candidates on the final mesh
    n_total = n_starts
    if warm_start is not None:
        # a saved cycle is already a good start: solve it on the final mesh directly
        fp = fine_problem()
        labels.append("warm start")
        r = fp.run(0, f"[{formulation.name}] start 1/{n_total} (warm start)",
                   trajectory_from_cycle(fp.tr, warm_start), True, homotopy, say)
        results.append(r)
        finals.append(r)
    n_gen = n_starts if warm_start is None else n_starts - 1
    mesh_note = f" on {search_f.intervals_per_phase} intervals/phase"
    gen: list[_StartResult] = []
    for i in range(n_gen):
        g = default_guess(formulation, None if i == 0 else rng, i)
        k = len(results)
        labels.append(f"generated loop {i}")
        r = prob.run(k, f"[{formulation.name}] start {k + 1}/{n_total} ({labels[-1]})"
                     f"{mesh_note}", guess_trajectory(prob.tr, g), False, homotopy, say)
        results.append(r)
        gen.append(r)
    best_gen = _best(gen)
    refine = None
    refine_only: dict[str, Any] | None = None
    if best_gen is not None:
        if not coarse:
            finals.append(best_gen)
        elif best_gen.accepted:
            fp = fine_problem()
            seed_cycle = build_cycle(prob.tr, best_gen.w, {})
            traj = trajectory_from_cycle(fp.tr, seed_cycle)
            tag = (f"[{formulation.name}] mesh refinement of start {best_gen.index + 1} to "
                   f"{formulation.intervals_per_phase} intervals/phase")
            refine = fp.run(best_gen.index, tag, traj, True, (1.0,), say)
            if not refine.accepted:  # retry with the cold-start barrier settings
                refine = fp.run(best_gen.index, tag + " (retry)", traj, False, (1.0,), say)
            refine_only = {"status": refine.status, "accepted": refine.accepted,
                           "iterations": refine.iterations,
                           "solve_time_s": refine.solve_time_s,
                           "average_power_W": refine.pavg if math.isfinite(refine.pavg)
                           else None,
                           "net_objective_W": refine.net if math.isfinite(refine.net)
                           else None, "timing_s": dict(refine.timing)}
            # the refined result's cost includes its coarse search
            refine.solve_time_s += best_gen.solve_time_s
            refine.iterations += best_gen.iterations
            finals.append(refine)
    final = _best(finals)
    if final is None or not final.accepted:
        # nothing accepted on the final mesh: report the best iterate found anywhere
        final = _best([r for r in (final, best_gen) if r is not None])
    if final is None:
        raise CycleOptimizationError(results[0].status, None,
                                     "cycle optimization failed: no finite iterate")
    on_search_mesh = coarse and any(final is r for r in gen)
    final_prob = prob if on_search_mesh else fine_problem()
    if on_search_mesh and final.accepted:
        say(f"[{formulation.name}] refinement rejected: returning the accepted solution on "
            f"{search_f.intervals_per_phase} intervals/phase")
    accepted = [r for r in results if r.accepted]
    del refine
    summary = {
        "status": final.status,
        "accepted": final.accepted,
        "iterations": final.iterations,
        "solve_time_s": final.solve_time_s,
        "total_solve_time_s": float(sum(r.solve_time_s for r in results))
        + (refine_only["solve_time_s"] if refine_only else 0.0),
        "build_time_s": prob.build_s + (fine.build_s if fine is not None and fine is not prob
                                        else 0.0),
        "n_starts": len(results),
        "n_accepted": len(accepted),
        "best_start": final.index,
        "constraint_violation": final.violation,
        "timing_s": final.timing,
        "homotopy": list(homotopy),
        "linear_solver": opts.linear_solver,
        "search_intervals_per_phase": search_f.intervals_per_phase,
        "intervals_per_phase": final_prob.tr.f.intervals_per_phase,
        "refinement": refine_only,
        "starts": [
            {"index": r.index, "label": labels[r.index], "status": r.status,
             "accepted": r.accepted, "iterations": r.iterations,
             "solve_time_s": r.solve_time_s,
             "average_power_W": r.pavg if math.isfinite(r.pavg) else None,
             "net_objective_W": r.net if math.isfinite(r.net) else None,
             "stages": r.stages, "timing_s": r.timing}
            for r in results
        ],
    }
    cycle = build_cycle(final_prob.tr, final.w, summary)
    if not final.accepted and not best_effort:
        raise CycleOptimizationError(final.status, cycle)
    return cycle


def _best(rs: list[_StartResult]) -> _StartResult | None:
    """Best accepted result by net objective; else the best finite iterate; else None."""
    ok = [r for r in rs if r.accepted]
    pool = ok if ok else [r for r in rs if np.all(np.isfinite(r.w))]
    if not pool:
        return None
    return max(pool, key=lambda r: (r.net if math.isfinite(r.net) else -math.inf,
                                    -r.violation))


class _Problem:
    """One transcription with its IPOPT solvers (cold-start and warm-start settings)."""

    def __init__(self, f: Formulation, model: Model, opts: SolverOptions) -> None:
        t0 = time.perf_counter()
        self.tr = Transcription(f, model)
        self.opts = opts
        self._solvers: dict[bool, Any] = {}
        self.gfun = ca.Function("g", [self.tr.w, self.tr.p], [self.tr.g])
        tr = self.tr
        self._stop = _StopRequest("cycle_stop", tr.w.numel(), tr.g.numel(), tr.p.numel())
        #: Time spent building the transcription and its solvers, s.
        self.build_s = time.perf_counter() - t0

    def solver(self, warm: bool) -> Any:
        if warm not in self._solvers:
            t0 = time.perf_counter()
            tr = self.tr
            self._solvers[warm] = ca.nlpsol(
                "cycle", "ipopt", {"x": tr.w, "f": tr.J, "g": tr.g, "p": tr.p},
                self.opts.ipopt(warm=warm) | {"iteration_callback": self._stop})
            self.build_s += time.perf_counter() - t0
        return self._solvers[warm]

    def run(self, index: int, label: str, traj: Trajectory, warm: bool,
            homotopy: tuple[float, ...], say: Callable[[str], None]) -> _StartResult:
        tr = self.tr
        solver = self.solver(warm)
        w = tr.pack(traj)
        t0 = time.perf_counter()
        iters = 0
        status = "not run"
        stages: list[str] = []
        timing: dict[str, float] = {}
        for k, fac in enumerate(homotopy):
            say(f"{label}, homotopy stage {k + 1}/{len(homotopy)} (penalty x{fac:g})")
            with _CtrlC(self._stop) as ctrl_c:
                sol = solver(x0=w, lbx=tr.lbw, ubx=tr.ubw, lbg=tr.lbg, ubg=tr.ubg, p=fac)
            ctrl_c.check()
            st = solver.stats()
            status = str(st["return_status"])
            iters += int(st.get("iter_count", 0))
            stages.append(status)
            for key, val in st.items():
                if key.startswith("t_wall_") and isinstance(val, float):
                    timing[key[7:]] = timing.get(key[7:], 0.0) + val
            w = np.asarray(sol["x"]).ravel()
        elapsed = time.perf_counter() - t0
        finite = bool(np.all(np.isfinite(w)))
        viol = _violation(tr, lambda v: self.gfun(v, 1.0), w) if finite else math.inf
        net, pavg = (_net_and_pavg(tr, w)[:2]) if finite else (-math.inf, -math.inf)
        ok = status in STATUS_ACCEPTED and finite and viol <= CONSTRAINT_TOL \
            and math.isfinite(net)
        say(f"{label}: {status}{'' if ok else ' (rejected)'}, {iters} iterations, "
            f"{elapsed:.2f} s, Pavg {pavg / 1e3:.2f} kW, net {net / 1e3:.2f} kW")
        return _StartResult(index, status, ok, iters, elapsed, w, net, pavg, viol, stages,
                            timing)


class _StopRequest(ca.Callback):
    """IPOPT iteration callback that asks IPOPT to stop (``User_Requested_Stop``) at its
    next iteration once ``stop`` is set; it reads nothing of the iterate."""

    def __init__(self, name: str, nx: int, ng: int, np_: int) -> None:
        ca.Callback.__init__(self)
        self.stop = False
        self._n = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1, "lam_p": np_}
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> Any:
        return ca.Sparsity.dense(self._n.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg: Any) -> list[int]:
        return [1 if self.stop else 0]


class _CtrlC:
    """Ctrl-C during an IPOPT solve: the solve stops at its next iteration, then
    ``check`` raises ``KeyboardInterrupt``.

    CasADi catches the ``KeyboardInterrupt`` raised inside IPOPT's callbacks, prints a
    warning and lets IPOPT go on (a campaign's optimizations then ran to their end). While
    the context is active, and only in the main thread with Python's default handler in
    place, SIGINT sets a flag and the solver's ``_StopRequest``. Outside a solve Python's
    own handler acts, once the running call returns: building a solver for the finest
    mesh (one CasADi call, about 3 s for formulation 1) finishes first.
    """

    def __init__(self, stop: _StopRequest | None = None) -> None:
        self._stop = stop

    def __enter__(self) -> _CtrlC:
        self.hit = False
        if self._stop is not None:
            self._stop.stop = False
        self._old: Any = None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._old = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def _on_sigint(self, signum: int, frame: Any) -> None:
        self.hit = True
        if self._stop is not None:
            self._stop.stop = True

    def check(self) -> None:
        if self.hit:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def build_cycle(tr: Transcription, w: np.ndarray, solver_summary: dict[str, Any]) -> Cycle:
    """Assemble a ``Cycle`` from an NLP solution vector."""
    traj = tr.unpack(w)
    t, s, ph = tr.times(traj)
    _, _, E, R, T = _net_and_pavg(tr, w)
    y = tr.model.outputs(s[:, :4], s[:, 4:6], tr.f.wind.velocity(s[:, 1]), smooth=True)
    meta = {
        "params": tr.model.params.to_dict(),
        "formulation": tr.f.describe(),
        "spin_sign_eps": tr.model.spin_sign_eps,
    }
    return Cycle(
        t=t, x=s[:, :4].copy(), u=s[:, 4:6].copy(), phase=ph.astype(int),
        phase_labels=tuple(p.label for p in tr.f.phases),
        phase_durations_s=tuple(float(d) for d in traj.durations), P=np.asarray(y["P"]),
        interval_tau=tr.tau.copy(), average_power_W=E / T, net_objective_W=(E - R) / T,
        energy_J=E, penalty_J=R, solver=solver_summary, metadata=meta,
    )


def spin_limit_sweep(
    rpm: tuple[float, ...] = SPIN_SWEEP_RPM, *, wind: WindProfile | None = None,
    n_starts: int = 3, seed: int = 0, intervals: int | None = None,
    progress: Callable[[str], None] | None = None,
    spin_limit_basis: Literal["radius", "diameter"] = "radius",
) -> list[Cycle]:
    """Formulation 4-3 for each spin limit (ascending rpm), each warm-started from the last.

    The previous limit's optimum is feasible for the next (looser) limit, so a
    warm start from it cannot make the net objective fall unless the solver
    fails; the first limit uses ``n_starts`` generated starts, later ones the
    warm start plus ``n_starts - 1`` generated starts. Should the net
    objective still fall below the previous limit's (a local optimum), the
    limit is solved again with twice the starts and another seed, and the
    better result kept; callers should still check monotonicity.
    """
    if list(rpm) != sorted(rpm):
        raise ValueError(f"spin_limit_sweep: rpm = {rpm!r} must be ascending")
    out: list[Cycle] = []
    prev: Cycle | None = None
    for r in rpm:
        f = formulation(4, 3, wind=wind, spin_limit_rpm=r, intervals_per_phase=intervals,
                        spin_limit_basis=spin_limit_basis)
        cyc = optimize(f, n_starts=n_starts, seed=seed, warm_start=prev, progress=progress)
        if prev is not None and cyc.net_objective_W < prev.net_objective_W:
            again = optimize(f, n_starts=2 * n_starts, seed=seed + 1, warm_start=prev,
                             progress=progress)
            cyc = again if again.net_objective_W > cyc.net_objective_W else cyc
        out.append(cyc)
        prev = cyc
    return out
