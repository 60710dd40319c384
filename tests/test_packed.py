"""Compiled and interpreted evaluation of the model agree."""

import pickle

import numpy as np

from magnus_mpc.model import Model
from magnus_mpc.packed import PackedFunction


def test_compiled_matches_casadi_evaluator():
    m = Model()
    f = m.output_function(smooth=False)
    fast, slow = PackedFunction(f), PackedFunction(f, compiled=False)
    assert fast.compiled and not slow.compiled  # the machine has a C compiler
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = np.array([rng.uniform(10, 700), rng.uniform(10, 700), *rng.normal(0, 4, 2)])
        u = np.array([rng.uniform(0, 5e4), rng.uniform(-30, 30)])
        w = np.array([rng.uniform(2, 15), rng.normal(0, 1)])
        a, b = fast(x, u, w, m.params.vector()), slow(x, u, w, m.params.vector())
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-9)
        ref = m.outputs(x, u, w)
        assert a[1] == ref["P"] or abs(a[1] - ref["P"]) < 1e-9 * abs(ref["P"]) + 1e-9


def test_packed_function_survives_pickling():
    m = Model()
    f = PackedFunction(m.dynamics(smooth=False))
    g = pickle.loads(pickle.dumps(f))
    args = (np.array([100.0, 100.0, 1.0, 0.0]), np.array([1e4, 20.0]), np.array([10.0, 0.0]),
            m.params.vector())
    np.testing.assert_array_equal(f(*args), g(*args))
