"""UKF in the closed loop on a scenario: estimation error, NIS consistency, step time.

Run: ``.venv/bin/python benchmarks/bench_ukf_world.py [--scenario turbulent-10]
[--seeds 10 11 12 13 14] [--duration 600] [--config FILE]`` (``--config``: a TOML file
with a ``[ukf]`` table, as ``simulate --config``). Last line: one JSON object.

The world's closed loop (``sim.closed_loop.run``: full truth plant, wind field,
sensors, faults) flies the baseline controller fed by the UKF's estimate (not the
truth). Errors are taken at the control samples against the truth at the same
instant, after the first 10 s; NEES uses the truth state and the true wind at
the ABM; the NIS band is the two-sided 95 % chi-square band of each joint
update's dimension.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.stats import chi2

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from sim.closed_loop import run
from sim.scenarios import get_scenario

T_SKIP_S = 10.0


class _Recording(UnscentedKalmanEstimator):
    """Keeps every returned covariance (the closed loop records only the means)."""

    def step(self, t, u, measurements):  # type: ignore[no-untyped-def]
        e = super().step(t, u, measurements)
        self.P_log.append(e.P)
        return e


def one(scenario: str, seed: int, duration_s: float | None, config: UKFConfig) -> dict:
    sc = get_scenario(scenario)
    est = _Recording(config=config, profile=sc.wind.profile)
    est.P_log = []
    r = run(BaselineController(), scenario=sc, estimator=est, duration_s=duration_s, seed=seed)
    ct = r.control["t"]
    idx = np.searchsorted(r.t, ct - 1e-9)
    k = ct > T_SKIP_S
    e = r.control["x_est"][k] - r.x[idx][k]
    ew = r.control["wind_est"][k] - r.wind[idx][k]
    err6 = np.hstack([e, ew])
    P6 = np.array(est.P_log)[k]
    nees = np.einsum("ni,ni->n", err6, np.linalg.solve(P6, err6[:, :, None])[:, :, 0])
    J = np.array(est.joint_nis)
    J = J[J[:, 0] > T_SKIP_S]
    lo, hi = chi2.ppf(0.025, J[:, 2]), chi2.ppf(0.975, J[:, 2])
    st = np.array(est.step_times_s)
    counts = {ch: {s: n for s, n in c.items() if n} for ch, c in est.counts.items()}
    return {
        "seed": seed,
        "simulated_s": r.duration_s,
        "estimation_rmse": {"position_m": float(np.sqrt(np.mean(e[:, :2] ** 2))),
                            "velocity_m_s": float(np.sqrt(np.mean(e[:, 2:] ** 2))),
                            "wind_m_s": float(np.sqrt(np.mean(ew**2)))},
        "wind_rmse_xz_m_s": [float(v) for v in np.sqrt(np.mean(ew**2, axis=0))],
        "wind_std_at_abm_m_s": [float(v) for v in np.std(r.wind[idx][k], axis=0)],
        "nis_in_band_fraction": float(np.mean((J[:, 1] > lo) & (J[:, 1] < hi))),
        "nis_per_dof_mean": float(np.mean(J[:, 1] / J[:, 2])),
        "nees_mean": float(np.mean(nees)),
        "nees_in_band_fraction": float(np.mean((nees > chi2.ppf(0.025, 6))
                                               & (nees < chi2.ppf(0.975, 6)))),
        "updates": len(J),
        "counts": counts,
        "ukf_step_ms": {"median": float(np.median(st) * 1e3),
                        "p99": float(np.percentile(st, 99) * 1e3)},
        "terminated_early": r.terminated_early,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="turbulent-10")
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 11, 12, 13, 14])
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--config", default=None,
                    help="TOML file with a [ukf] table of UKFConfig fields (as simulate --config)")
    a = ap.parse_args(argv)
    if a.duration is not None and not 0 < a.duration <= 86400:
        ap.error(f"--duration = {a.duration!r} s must be in (0, 86400]")
    if any(s < 0 for s in a.seeds):
        ap.error(f"--seeds must be integers >= 0, got {a.seeds}")
    try:  # before any work: a bad name or file is one line, not a traceback
        get_scenario(a.scenario)
        cfg = UKFConfig.from_toml(a.config, section="ukf") if a.config else UKFConfig()
    except (OSError, ValueError) as exc:
        ap.error(str(exc))
    runs = [one(a.scenario, s, a.duration, cfg) for s in a.seeds]
    agg = {key: float(np.mean([r["estimation_rmse"][key] for r in runs]))
           for key in ("position_m", "velocity_m_s", "wind_m_s")}
    return {
        "scenario": a.scenario,
        "seeds": a.seeds,
        "estimation_rmse_mean": agg,
        "nis_in_band_fraction_mean": float(np.mean([r["nis_in_band_fraction"] for r in runs])),
        "nis_in_band_fraction_min": float(np.min([r["nis_in_band_fraction"] for r in runs])),
        "ukf_step_ms_median": float(np.median([r["ukf_step_ms"]["median"] for r in runs])),
        "runs": runs,
    }


if __name__ == "__main__":
    print(json.dumps(main()))
