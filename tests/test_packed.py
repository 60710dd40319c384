"""Compiled and interpreted evaluation of the model agree."""

import pickle

import casadi as ca
import numpy as np
import pytest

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
        # uncompiled: CasADi's buffer interface gives Function.call's numbers exactly
        ref_call = np.concatenate([np.asarray(v).ravel(order="F") for v in f.call(
            [x, u, w, m.params.vector()])])
        np.testing.assert_array_equal(b, ref_call)
        ref = m.outputs(x, u, w)
        assert a[1] == ref["P"] or abs(a[1] - ref["P"]) < 1e-9 * abs(ref["P"]) + 1e-9


def test_packed_function_survives_pickling():
    m = Model()
    f = PackedFunction(m.dynamics(smooth=False))
    g = pickle.loads(pickle.dumps(f))
    args = (np.array([100.0, 100.0, 1.0, 0.0]), np.array([1e4, 20.0]), np.array([10.0, 0.0]),
            m.params.vector())
    np.testing.assert_array_equal(f(*args), g(*args))


def test_call_takes_mixed_arguments_and_checks_their_count():
    """Arrays (flattened column-major), tuples and floats fill the input in order; a
    wrong total is refused whatever the arguments' split."""
    a = ca.SX.sym("a", 2, 2)
    b = ca.SX.sym("b", 2)
    c = ca.SX.sym("c")
    f = ca.Function("mixed", [a, b, c], [ca.vertcat(ca.vec(a) * c, b)])
    A = np.array([[1.0, 2.0], [3.0, 4.0]])
    want = np.array([1.0, 3.0, 2.0, 4.0, 0.0, 0.0]) * 2.0
    want[4:] = [5.0, 6.0]
    for pf in (PackedFunction(f), PackedFunction(f, compiled=False)):
        assert np.array_equal(pf(A, (5.0, 6.0), 2.0), want)
        assert np.array_equal(pf(A, np.array([5, 6]), np.float64(2.0)), want)
        for bad in ((A, (5.0,), 2.0), (A, (5.0, 6.0), 2.0, 1.0), (A, A, 2.0)):
            with pytest.raises((ValueError, RuntimeError)):
                pf(*bad)


@pytest.mark.parametrize("compiled", [True, False])
def test_views_evaluate_as_the_call_does_and_survive_pickling(compiled):
    """``inputs()`` / ``evaluate()`` / ``outputs()`` give what ``__call__`` gives, also
    after a pickle round trip (which rebuilds the buffers) and for a mapped Function."""
    m = Model()
    f = m.output_function(smooth=False).map(3)
    pf = PackedFunction(f, compiled=compiled)
    rng = np.random.default_rng(5)
    args = (rng.uniform(50, 500, (4, 3)), rng.uniform(0, 3e4, (2, 3)), rng.uniform(2, 12, (2, 3)),
            np.tile(m.params.vector()[:, None], (1, 3)))
    want = pf(*args)
    for g in (pf, pickle.loads(pickle.dumps(pf))):
        for view, a in zip(g.inputs(), args, strict=True):
            assert view.shape == a.shape
            view[...] = a
        out = g.evaluate()
        assert np.array_equal(out, want)
        (y,) = g.outputs()
        assert y.shape == (f.size1_out(0), f.size2_out(0))
        assert np.array_equal(y, want.reshape(y.shape, order="F"))
