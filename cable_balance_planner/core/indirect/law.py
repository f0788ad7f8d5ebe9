"""
The exact control law and the BVP's right-hand side compiled together: one C call per evaluation.

`limits.ConstrainedSystem` evaluates its right-hand side as the margins' affine terms
(compiled CasADi), the per-node QP (`pdas`) and f (compiled CasADi): three calls, each
with ~30-40 us of Python and conversion around a few microseconds of work per node. On the
meshes of solve_bvp (30-100 nodes) that overhead is half the cost. ``law.c`` does the
three at every node in one call: the CasADi code of the two one-node functions
(`limit_library.build_law_functions`), ``pdas.c`` and the loop are one library, built once per
number of cables into the compile cache (`codegen.compile_source`). Without a compiler
the system uses its NumPy path (same results).
"""

import ctypes
from functools import lru_cache
import os

import numpy as np

from .margins import n_margins
from .pdas import PDAS_ITERATIONS, PDAS_TOL, SOURCE as PDAS_SOURCE
from .pmp import N_CORE
from ..model.codegen import compile_source

LAW_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'law.c')


class CompiledLaw:
    """
    ``cbp_law`` of a library: the exact law (and f) at m states.

    Parameters
    ----------
    function : ctypes function
        ``cbp_law`` of ``law.c``.
    n_cables : int
        Number of cables.
    speed : bool
        Built with the speed limit's margins.

    """

    def __init__(self, function, n_cables, speed):
        self._function = function
        self.n = n_cables
        self.n_y = N_CORE + n_cables
        self.k = n_margins(n_cables, speed)

    def __call__(self, y, mc, theta, lim, rows, active, with_f):
        """
        Evaluate the law at states y.

        Parameters
        ----------
        y : ndarray, shape (n_y, m)
            States, one column per node.
        mc : ndarray, shape (n,)
            Counterweights, kg.
        theta, lim : ndarray
            The robot's parameter vector and the limit vector of `limits`.
        rows : ndarray of int, shape (r,)
            The margins of the limits that are on (the law's rows).
        active : ndarray of bool, shape (m, r)
            Working sets to start from.
        with_f : bool
            Also evaluate f where the law converged.

        Returns
        -------
        q : ndarray, shape (m, n)
        A : ndarray, shape (m, k, n)
        b : ndarray, shape (m, k)
        tau : ndarray, shape (m, n)
        lam : ndarray, shape (m, k)
            The law's multipliers on its rows, zero elsewhere.
        active : ndarray of bool, shape (m, r)
        status : ndarray of uint8, shape (m,)
            1 converged, 0 no KKT point, 2 singular working set (as ``pdas.c``).
        f : ndarray, shape (n_y, m), or None
            Valid at the nodes of status 1 (None unless `with_f`).

        """
        n, n_y, k = self.n, self.n_y, self.k
        m, r = y.shape[1], rows.size
        y_nodes = np.ascontiguousarray(y.T, dtype=np.float64)
        mc = np.ascontiguousarray(mc, dtype=np.float64).ravel()
        theta = np.ascontiguousarray(theta, dtype=np.float64).ravel()
        lim = np.ascontiguousarray(lim, dtype=np.float64).ravel()
        rows = np.ascontiguousarray(rows, dtype=np.intc)
        active = np.array(active, dtype=bool, order='C')     # one byte each, as in C
        q, A, b = np.empty((m, n)), np.empty((m, k, n)), np.empty((m, k))
        tau, lam, status = np.empty((m, n)), np.empty((m, k)), np.empty(m, np.uint8)
        f = np.empty((m, n_y)) if with_f else None
        pointers = [v.ctypes.data for v in (rows, y_nodes, mc, theta, lim, active, q, A, b,
                                            tau, lam)]
        code = self._function(m, n, n_y, k, r, *pointers,
                              f.ctypes.data if with_f else None, status.ctypes.data,
                              PDAS_ITERATIONS, PDAS_TOL, PDAS_TOL)
        if code != 0:
            raise RuntimeError(f'cbp_law failed with code {code}')
        return q, A, b, tau, lam, active, status, (f.T if with_f else None)


@lru_cache(maxsize=None)
def compiled_law(n_cables, speed, build, key_files):
    """
    Return the `CompiledLaw` of n cables, or None (no compiler, or it failed).

    Parameters
    ----------
    n_cables : int
        Number of cables.
    speed : bool
        With the speed limit's margins (`margins.n_margins`).
    build : callable
        ``build(n, speed)`` returns the CasADi functions ``cbp_law_affine`` and ``cbp_law_f``.
    key_files : tuple of str
        Sources of `build` and the model (they key the cache, with this file).

    """
    files = [*key_files, os.path.abspath(__file__)]
    name = f'cbp_law_{n_cables}' + ('_speed' if speed else '')
    library = compile_source([PDAS_SOURCE, LAW_SOURCE], name,
                             functions=lambda: build(n_cables, speed), key_files=files)
    if library is None:
        return None
    function = library.cbp_law
    function.restype = ctypes.c_int
    function.argtypes = ([ctypes.c_int] * 5 + [ctypes.c_void_p] * 13
                         + [ctypes.c_int, ctypes.c_double, ctypes.c_double])
    return CompiledLaw(function, n_cables, speed)
