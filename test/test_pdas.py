"""
The exact control law's per-node QP: the compiled active-set method against the NumPy one.

Both solve min tau^T tau + q^T tau subject to A tau + b >= 0 at every node; the compiled
method (`pdas.c`) must give what the NumPy method gives (same torques, multipliers, active
sets and convergence flags), and both must satisfy the KKT conditions of the problem.
"""

from cable_balance_planner.core.indirect import pdas
from cable_balance_planner.core.model import codegen
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest


def random_problems(rng, m, n, k):
    """Return m nodes of n torques and k margins, some with crossing limits."""
    q = 3.0 * rng.normal(size=(m, n))
    A = rng.normal(size=(m, k, n))
    b = rng.normal(size=(m, k)) + rng.uniform(0.0, 2.0, size=(m, 1))
    # every fourth node: row 1 = -row 0 and b_0 + b_1 < 0 (A_0 tau >= -b_0 > b_1 >= ...):
    # no tau satisfies both, no KKT point
    bad = np.arange(0, m, 4)
    A[bad, 1] = -A[bad, 0]
    b[bad, 1] = -b[bad, 0] - 1.0
    start = np.zeros((m, k), bool)
    for i in range(m):                       # warm starts of at most n rows, as the law's
        start[i, rng.choice(k, size=rng.integers(0, n + 1), replace=False)] = True
    return q, A, b, start


def assert_kkt(q, A, b, tau, lam, active, converged):
    """Stationarity, feasibility, dual feasibility and complementarity where converged."""
    c = converged
    g = np.einsum('mkn,mn->mk', A, tau) + b
    stationarity = 2.0 * tau + q - np.einsum('mkn,mk->mn', A, lam)
    scale = 1.0 + np.abs(q).max()
    assert np.abs(stationarity[c]).max() <= 1e-9 * scale
    assert g[c].min() >= -1e-9 * scale
    assert lam[c].min() >= 0.0
    assert np.abs(lam * g)[c].max() <= 1e-9 * scale ** 2
    assert not np.any(lam[~active])


@pytest.fixture(autouse=True)
def compiled_method():
    if not (codegen.jit_enabled() and codegen.c_compiler()):
        pytest.skip('no C compiler (or CABLE_BALANCE_PLANNER_JIT=0): NumPy only')
    # with a compiler the C method must be there (a missing pdas.c in an installed copy
    # would otherwise only make the law slower)
    assert pdas.compiled()


@pytest.mark.parametrize('n', [3, 4, 6])
def test_the_compiled_method_gives_the_numpy_result(n):
    rng = np.random.default_rng(n)
    k = 4 * n + 1
    q, A, b, start = random_problems(rng, 400, n, k)
    tau, lam, active, converged = pdas.pdas(q, A, b, start)
    tau_np, lam_np, active_np, converged_np = pdas.pdas_numpy(q, A, b, start)
    assert_array_equal(converged, converged_np)
    assert 0.1 < converged.mean() < 0.9                       # both kinds of nodes
    assert not converged[::4].any()                           # the crossing limits
    c = converged
    assert_array_equal(active[c], active_np[c])
    assert_allclose(tau[c], tau_np[c], rtol=1e-9, atol=1e-9)
    assert_allclose(lam[c], lam_np[c], rtol=1e-9, atol=1e-9)
    assert_kkt(q, A, b, tau, lam, active, converged)
    assert active.sum(axis=1).max() <= n
    assert_array_equal(start, random_problems(np.random.default_rng(n), 400, n, k)[3])


def test_a_singular_working_set_is_solved_by_the_numpy_method():
    """Two equal rows in the start set: the C code hands that node to NumPy's least squares."""
    rng = np.random.default_rng(5)
    n, k = 3, 13
    q, A, b, start = random_problems(rng, 40, n, k)
    A[7, 3] = A[7, 2]
    b[7, 3] = b[7, 2]
    start[7] = False
    start[7, [2, 3]] = True
    out = pdas.pdas(q, A, b, start)
    reference = pdas.pdas_numpy(q[7:8], A[7:8], b[7:8], start[7:8])
    for value, expected in zip(out, reference):
        assert_allclose(value[7], expected[0], atol=1e-12)
    assert out[3][7]
    assert_kkt(q, A, b, *out)


def test_without_the_compiler_the_numpy_method_answers(monkeypatch):
    rng = np.random.default_rng(1)
    q, A, b, start = random_problems(rng, 30, 3, 13)
    monkeypatch.setenv('CABLE_BALANCE_PLANNER_JIT', '0')
    pdas._library.cache_clear()
    try:
        assert not pdas.compiled()
        out = pdas.pdas(q, A, b, start)
    finally:
        monkeypatch.delenv('CABLE_BALANCE_PLANNER_JIT')
        pdas._library.cache_clear()
    for value, expected in zip(out, pdas.pdas_numpy(q, A, b, start)):
        assert_array_equal(value, expected)
    assert pdas.compiled()
