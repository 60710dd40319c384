"""Model.xdot throughput on a batch of 10,000 states.

Run: ``.venv/bin/python benchmarks/bench_model.py``. Last line: one JSON object.
The batched call is compared, in the same run, with one call per state, so the
ratio is meaningful on a shared, noisy machine.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from magnus_mpc.model import Model


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> dict:
    m = Model()
    rng = np.random.default_rng(0)
    n = 10_000
    x = np.column_stack([rng.uniform(10, 700, n), rng.uniform(32, 700, n),
                         rng.normal(0, 4, (n, 2))])
    u = np.column_stack([rng.uniform(0, 5e4, n), rng.uniform(-30, 30, n)])
    w = np.tile([10.0, 0.0], (n, 1))
    t_batch = _best(lambda: m.xdot(x, u, w), 20)
    k = 1000
    t_single = _best(lambda: [m.xdot(x[i], u[i], w[i]) for i in range(k)], 3) * (n / k)
    t_out = _best(lambda: m.outputs(x, u, w), 20)
    return {
        "batch": n,
        "xdot_states_per_s": n / t_batch,
        "outputs_states_per_s": n / t_out,
        "single_call_states_per_s": n / t_single,
        "batch_speedup_vs_single_calls": t_single / t_batch,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    print(json.dumps(main()))
