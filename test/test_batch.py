"""BatchedFunction: the same numbers as CasADi's own mapped call, node first, dense."""

from cable_balance_planner.core.indirect.limit_library import limit_functions
from cable_balance_planner.core.indirect.margins import N_LIM, n_margins
from cable_balance_planner.core.indirect.pmp import _canonical_functions
from cable_balance_planner.core.model.batch import BatchedFunction
import casadi as ca
import numpy as np
from numpy.testing import assert_array_equal
import pytest


def reference(function, args, m):
    """Evaluate node by node with CasADi's DM call: list of (m, rows, cols)."""
    out = [np.zeros((m,) + function.sparsity_out(i).shape) for i in range(function.n_out())]
    for k in range(m):
        node = [a[:, k] if a.shape[1] == m else a[:, 0] for a in args]
        for i, value in enumerate(function.call([ca.DM(v) for v in node])):
            out[i][k] = np.array(value)
    return out


def test_sparse_outputs_and_shared_inputs():
    x, p = ca.SX.sym('x', 3), ca.SX.sym('p', 2)
    f = ca.Function('f', [x, p], [ca.jacobian(ca.vertcat(x[0] * p[0], x[2] ** 2, p[1]), x),
                                  x[1] + p[1]])
    batched = BatchedFunction(f, (False, True))
    rng = np.random.default_rng(3)
    for m in (1, 5, 7, 5):                       # a repeated size reuses its buffers
        args = [rng.normal(size=(3, m)), rng.normal(size=(2, 1))]
        for got, want in zip(batched(*args), reference(f, args, m)):
            assert got.shape == want.shape
            assert_array_equal(got, want)


@pytest.mark.parametrize('library', ['canonical', 'limits'])
def test_the_compiled_jacobians_agree_with_the_dm_call(library):
    rng = np.random.default_rng(5)
    m, n = 6, 3
    if library == 'canonical':
        f = _canonical_functions(n)['f_jac']
        args = [rng.normal(size=(12 + n, m)), rng.uniform(size=(n, 1)),
                rng.uniform(1.0, 2.0, size=(14, 1))]
        shared = (False, True, True)
    else:
        f = limit_functions(n, True)['f_jac']
        args = [rng.normal(size=(12 + n, m)), rng.normal(size=(n, m)),
                rng.uniform(size=(n_margins(n, True), m)), rng.uniform(size=(n, 1)),
                rng.uniform(1.0, 2.0, size=(14, 1)),
                rng.uniform(1.0, 2.0, size=(N_LIM + 2 * n, 1))]
        shared = (False, False, False, True, True, True)
    for got, want in zip(BatchedFunction(f, shared)(*args), reference(f, args, m)):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_threads_have_their_own_buffers():
    """Concurrent calls (the node's worker threads) give each caller its own numbers."""
    from concurrent.futures import ThreadPoolExecutor
    x = ca.SX.sym('x', 4)
    batched = BatchedFunction(ca.Function('f', [x], [ca.sin(x) * x[0]]), (False,))
    rng = np.random.default_rng(1)
    inputs = [rng.normal(size=(4, 50)) for _ in range(64)]

    def work(a):
        for _ in range(20):
            out = batched(a)[0][:, :, 0].T
        return out

    with ThreadPoolExecutor(max_workers=8) as pool:
        results = list(pool.map(work, inputs))
    for a, out in zip(inputs, results):
        assert_array_equal(out, np.sin(a) * a[0])
