"""
Evaluate a CasADi function at many mesh nodes at once, NumPy in and out.

Calling a ``casadi.Function`` with (rows, m) DM arguments maps it over the m columns, but
the Python layer then converts every output, sparse Jacobians included, element by element
into a dense DM and then a NumPy array: for the Jacobians of the BVP that conversion costs
more than the evaluation. `BatchedFunction` maps the function once per number of nodes
(`casadi.Function.map` with the shared inputs not repeated), binds NumPy buffers to it
(`casadi.Function.buffer`: no copies through DM) and scatters the nonzeros into dense
(m, rows, cols) arrays with precomputed indices. A buffer binds one set of arrays at a
time, so every thread has its own (the node plans in worker threads).
"""

from collections import OrderedDict
import threading

import numpy as np

# Mapped functions kept per BatchedFunction (solve_bvp evaluates a few mesh sizes at a time).
MAP_CACHE = 8


class BatchedFunction:
    """
    A CasADi function evaluated at m nodes per call.

    Parameters
    ----------
    function : casadi.Function
        Inputs and outputs of one node.
    shared : sequence of bool
        Per input: True if it is the same at every node (passed as one column).

    """

    def __init__(self, function, shared):
        self.function = function
        self.shared = tuple(bool(s) for s in shared)
        self._local = threading.local()
        self._outputs = []
        for i in range(function.n_out()):
            sparsity = function.sparsity_out(i)
            rows, cols = sparsity.size1(), sparsity.size2()
            r, c = sparsity.get_triplet()
            self._outputs.append((rows, cols, sparsity.nnz(),
                                  np.asarray(r) * cols + np.asarray(c)))

    def _mapped(self, m):
        """Return this thread's (buffer, evaluate) of the function mapped over m nodes."""
        maps = getattr(self._local, 'maps', None)
        if maps is None:
            maps = self._local.maps = OrderedDict()
        if m not in maps:
            mapped = self.function.map(m, list(self.shared), [False] * len(self._outputs), {})
            maps[m] = mapped.buffer()
            if len(maps) > MAP_CACHE:
                maps.popitem(last=False)
        maps.move_to_end(m)
        return maps[m]

    def __call__(self, *args):
        """
        Evaluate at every node.

        Parameters
        ----------
        *args : ndarray
            Shape (rows, m) for a node input, (rows, 1) or (rows,) for a shared one.

        Returns
        -------
        list of ndarray, shape (m, rows, cols)
            Each output, dense, node first.

        """
        m = next(np.shape(a)[1] for a, s in zip(args, self.shared) if not s)
        buffer, evaluate = self._mapped(m)
        inputs = [np.ascontiguousarray(np.asarray(a, dtype=float).ravel(order='F') if s
                                       else np.asarray(a, dtype=float).T).ravel()
                  for a, s in zip(args, self.shared)]
        for i, a in enumerate(inputs):
            buffer.set_arg(i, memoryview(a))
        nonzeros = [np.empty(m * nnz) for _, _, nnz, _ in self._outputs]
        for i, nz in enumerate(nonzeros):
            buffer.set_res(i, memoryview(nz))
        evaluate()
        out = []
        for (rows, cols, nnz, index), nz in zip(self._outputs, nonzeros):
            dense = np.zeros((m, rows * cols))
            dense[:, index] = nz.reshape(m, nnz)
            out.append(dense.reshape(m, rows, cols))
        return out

    def columns(self, *args):
        """Evaluate a function of column outputs: each output as (rows, m), one column a node."""
        return [v[:, :, 0].T for v in self(*args)]
