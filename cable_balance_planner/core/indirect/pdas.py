"""
The exact control law's problem at each node: a strictly convex QP, by primal-dual active set.

At a given state the torques of the exact law (`limits.ConstrainedSystem`, ``exact=True``)
minimise tau^T tau + q^T tau subject to the margins A tau + b >= 0 of the mixed limits.
`pdas` solves that problem at every mesh node: in compiled C (``pdas.c``, built once into
the compile cache of `codegen`) when a compiler is available, else with the NumPy method
`pdas_numpy`, vectorised over the nodes. Both take the same steps and give the same
result to rounding; a node whose working-set system is singular in C is solved again by
the NumPy method (its least-squares fallback). The C method is what makes the law cheap:
in NumPy its loop over the nodes' small systems costs as much as the compiled model.
"""

import ctypes
from functools import lru_cache
import os

import numpy as np

from ..model.codegen import compile_source

# Iterations of the active-set method, and its tolerance on the normalised margins and
# (relative to the torque scale) the multipliers.
PDAS_ITERATIONS = 30
PDAS_TOL = 1e-12
SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'pdas.c')


@lru_cache(maxsize=None)
def _library():
    """Return the compiled ``cbp_pdas`` function, or None (then NumPy)."""
    library = compile_source([SOURCE], 'cbp_pdas')
    if library is None:
        return None
    function = library.cbp_pdas
    function.restype = ctypes.c_int
    # pointers as plain addresses: ndpointer's checks cost more than the C call
    function.argtypes = ([ctypes.c_int] * 3 + [ctypes.c_void_p] * 7
                         + [ctypes.c_int, ctypes.c_double, ctypes.c_double])
    return function


def compiled():
    """Whether `pdas` runs the compiled method."""
    return _library() is not None


def pdas(q, A, b, active):  # noqa: D417 (q, A, b: the terms of the formula)
    """
    Minimise tau^T tau + q^T tau subject to A tau + b >= 0 at every node, exactly.

    Compiled when possible (`compiled`), else `pdas_numpy`; same parameters and returns.
    """
    function = _library()
    if function is None:
        return pdas_numpy(q, A, b, active)
    m, k, n = A.shape
    start = np.ascontiguousarray(active, dtype=bool)
    out_active = start.copy()               # bool is one byte: the C code's unsigned char
    tau, lam = np.empty((m, n)), np.empty((m, k))
    status = np.empty(m, np.uint8)
    q, A, b = (np.ascontiguousarray(v, dtype=np.float64) for v in (q, A, b))
    if function(m, k, n, *(v.ctypes.data for v in (q, A, b, out_active, tau, lam, status)),
                PDAS_ITERATIONS, PDAS_TOL, PDAS_TOL) != 0:
        return pdas_numpy(q, A, b, active)
    resolve_singular(status, q, A, b, start, tau, lam, out_active)
    return tau, lam, out_active, status == 1


def resolve_singular(status, q, A, b, start, tau, lam, active, rows=slice(None)):
    """
    Solve again by `pdas_numpy`, in place, the nodes the C method found singular.

    Nodes of status 2 (a singular working-set system) get the NumPy method's torques,
    multipliers, active sets and status, from their start sets; `rows` selects the law's
    rows of A and b (all by default). Returns whether there were any.
    """
    singular = np.flatnonzero(status == 2)
    if singular.size:
        (tau[singular], lam[singular], active[singular],
         status[singular]) = pdas_numpy(q[singular], A[singular][:, rows],
                                        b[singular][:, rows], start[singular])
    return bool(singular.size)


def pdas_numpy(q, A, b, active):  # noqa: D417 (q, A, b: the terms of the formula)
    """
    Minimise tau^T tau + q^T tau subject to A tau + b >= 0 at every node, exactly (NumPy).

    A primal-dual active-set method (Hintermueller, Ito and Kunisch, 2002) vectorised over
    the nodes: each iteration solves the equality-constrained problem of the working set W
    and takes as the next W the rows with lam_k - c_k g_k > 0 (c_k = 2 / |A_k|^2), at most
    n of them. With the Hessian 2 I the problem of W is a projection: tau = tau_0 +
    A_W^T lam_W / 2 from tau_0 = -q / 2, with (A_W A_W^T / 2) lam_W = -g_W(tau_0), so each
    iteration solves only a k x k system per node, and none where W is empty. Started from
    the last active sets it typically stops after one or two iterations.

    Parameters
    ----------
    q : ndarray, shape (m, n)
    A : ndarray, shape (m, k, n)
    b : ndarray, shape (m, k)
    active : ndarray of bool, shape (m, k)
        Working set to start from.

    Returns
    -------
    tau : ndarray, shape (m, n)
    lam : ndarray, shape (m, k)
        Multipliers (>= 0, zero off the active set).
    active : ndarray of bool, shape (m, k)
    converged : ndarray of bool, shape (m,)
        False where the iterations found no KKT point (an empty feasible set).

    """
    m, k, n = A.shape
    tau_0 = -0.5 * q
    g_0 = np.einsum('mkn,mn->mk', A, tau_0) + b
    G = 0.5 * np.einsum('mkn,mjn->mkj', A, A)        # dg/dlam_W on W: A A^T / 2
    c = 1.0 / np.maximum(np.diagonal(G, axis1=1, axis2=2), 1e-300)
    tol = PDAS_TOL * (1.0 + np.max(np.abs(q), axis=1))
    lam = np.zeros((m, k))
    active = np.array(active, dtype=bool)
    converged = np.zeros(m, bool)
    todo = np.arange(m)
    for _ in range(PDAS_ITERATIONS):
        aa = active[todo]
        lt = np.zeros((todo.size, k))
        some = np.flatnonzero(aa.any(axis=1))
        if some.size:
            a = aa[some]
            lt[some] = solve_batched(working_set_matrix(G[todo[some]], a),
                                     -(a * g_0[todo[some]]))
        gt = g_0[todo] + np.einsum('mkj,mj->mk', G[todo], lt)
        lam[todo] = lt
        ok = np.all(lt >= -tol[todo, None], axis=1) & np.all(gt >= -PDAS_TOL, axis=1)
        converged[todo[ok]] = True
        score = lt - c[todo] * gt
        new = score > 0.0
        # at most n rows: the n of the highest score (independent rows, else singular)
        crowded = np.flatnonzero(new.sum(axis=1) > n)
        if crowded.size:
            rank = np.argsort(-score[crowded], axis=1)[:, :n]
            new[crowded] = False
            new[crowded[:, None], rank] = True
        active[todo] = np.where(ok[:, None], aa, new)
        todo = todo[~ok]
        if todo.size == 0:
            break
    tau = tau_0 + 0.5 * np.einsum('mkn,mk->mn', A, lam)
    lam = np.where(active, np.maximum(lam, 0.0), 0.0)
    return tau, lam, active, converged


def working_set_matrix(S, active):
    """
    Return the system of the working set's multipliers, shape (m, k, k).

    S = A A^T / 2 on the rows and columns of W (`active`), the identity on the others, whose
    multipliers are zero: the matrix of `pdas_numpy` and of the law's derivatives.
    """
    k = S.shape[1]
    M = np.where(active[:, :, None] & active[:, None, :], S, 0.0)
    M[:, np.arange(k), np.arange(k)] += ~active
    return M


def solve_batched(M, rhs):
    """np.linalg.solve of stacked systems; least squares for the (rare) singular ones."""
    vector = rhs.ndim == 2
    try:
        x = np.linalg.solve(M, rhs[..., None] if vector else rhs)
        return x[..., 0] if vector else x
    except np.linalg.LinAlgError:
        out = np.empty(rhs.shape)
        for i in range(M.shape[0]):
            out[i] = np.linalg.lstsq(M[i], rhs[i], rcond=None)[0]
        return out
