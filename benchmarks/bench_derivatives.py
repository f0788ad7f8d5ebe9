"""
Measure the ways to get the canonical system's exact Jacobian, the solver's hot path.

Run from the repository root::

    .venv/bin/python benchmarks/bench_derivatives.py   # SymPy rows need `pip install sympy`

Times building the functions and evaluating f and df/dy, df/dmc at 50 mesh nodes, for the
paper's robot, with (1) CasADi SX evaluated by CasADi's virtual machine, (2) the same
functions compiled to C (what the planner uses), and (3) SymPy: the same model stated in
SymPy, differentiated symbolically and turned into NumPy code by ``lambdify`` with common
subexpression elimination.
"""

import multiprocessing
import os
import statistics
import sys
import time

from cable_balance_planner.core.indirect.pmp import _canonical_functions
from cable_balance_planner.core.model import codegen
from cable_balance_planner.core.model.dynamics import robot_theta
from cable_balance_planner.core.model.robot import paper_robot
import numpy as np

NODES = 50


def timed(fn, repeat=20):
    """Return the median seconds of `repeat` calls."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def sympy_functions(robot, log=print):
    """State the model in SymPy, differentiate it, lambdify f and its Jacobian."""
    import sympy as sp

    t0 = time.perf_counter()

    n = robot.n_cables
    y = sp.Matrix(sp.symbols(f'y0:{12 + n}'))
    mc = sp.Matrix(sp.symbols(f'mc0:{n}'))
    tau = sp.Matrix(sp.symbols(f'tau0:{n}'))
    X, V, psi_1, psi_2 = y[0:3, 0], y[3:6, 0], y[6:9, 0], y[9:12, 0]
    P = sp.Matrix(robot.P)
    m, r, j, c, g = (robot.mass, robot.pulley_radius, robot.pulley_inertia, robot.damping,
                     robot.gravity)
    L = sp.Matrix([sp.sqrt(sum((X[k] - P[i, k]) ** 2 for k in range(3))) for i in range(n)])
    J = L.jacobian(X)
    J_dot = sp.Matrix(n, 3, lambda i, k: sum(sp.diff(J[i, k], X[q]) * V[q] for q in range(3)))
    Mc = sp.diag(*mc)
    M_t = r * (m * sp.eye(3) + J.T * Mc * J) + (j / r) * J.T * J
    N_t = J.T * ((j / r) * J_dot + r * Mc * J_dot + (c / r) * J) * V
    G_t = r * (sp.Matrix([0, 0, m * g]) + J.T * (mc * g))
    M_inv = M_t.inv(method='ADJ')
    X_ddot = M_inv * (-J.T * tau - N_t - G_t)
    H = (tau.T * tau)[0] + (psi_1.T * V)[0] + (psi_2.T * X_ddot)[0]
    x = sp.Matrix([*X, *V])
    f = sp.Matrix([*V, *X_ddot, *(-sp.Matrix([H]).jacobian(x)).T,
                   *(-sp.Matrix([H]).jacobian(mc)).T])
    tau_star = (J * M_inv * psi_2) / 2
    f = f.subs(dict(zip(tau, tau_star)))
    log(f'  SymPy: f stated after {time.perf_counter() - t0:.1f} s')
    args = [*y, *mc]
    fun = sp.lambdify(args, f, modules='numpy', cse=True)
    log(f'  SymPy: f lambdified after {time.perf_counter() - t0:.1f} s')
    jacobian = f.jacobian(y).row_join(f.jacobian(mc))
    log(f'  SymPy: Jacobian derived after {time.perf_counter() - t0:.1f} s')
    jac = sp.lambdify(args, jacobian, modules='numpy', cse=True)
    log(f'  SymPy: Jacobian lambdified after {time.perf_counter() - t0:.1f} s')
    return fun, jac


def _sympy_row(queue):
    """Build and time the SymPy functions (in a child process, so it can be given up)."""
    robot = paper_robot()
    t0 = time.perf_counter()
    fun, jac = sympy_functions(robot, log=lambda text: print(text, file=sys.stderr, flush=True))
    build = time.perf_counter() - t0
    y, mc = _inputs()
    args = [*y, *np.repeat(mc, NODES, axis=1)]
    queue.put((build, timed(lambda: fun(*args), 5), timed(lambda: jac(*args), 5)))


def _inputs():
    rng = np.random.default_rng(0)
    y = rng.normal(scale=0.1, size=(15, NODES))
    y[0:3] = np.array([[0.1], [0.1], [0.8]])
    return y, np.array([[1.0], [0.5], [2.0]])


def main():
    """Print the table."""
    limit = float(sys.argv[1]) if len(sys.argv) > 1 else 900.0   # seconds for SymPy
    robot = paper_robot()
    y, mc = _inputs()
    theta = robot_theta(robot)
    print(f'{"method":34s} {"build s":>9s} {"f ms":>8s} {"jac ms":>8s}   (at {NODES} nodes)')
    t0 = time.perf_counter()
    os.environ['CABLE_BALANCE_PLANNER_JIT'] = '0'
    vm = _canonical_functions.__wrapped__(3)
    build_vm = time.perf_counter() - t0
    os.environ['CABLE_BALANCE_PLANNER_JIT'] = '1'
    for name, fns, build in (('CasADi SX, virtual machine', vm, build_vm),):
        print(f'{name:34s} {build:9.3f} {timed(lambda: fns["f"](y, mc, theta)) * 1e3:8.3f} '
              f'{timed(lambda: fns["f_jac"](y, mc, theta)) * 1e3:8.3f}')
    cache = os.path.join(codegen.cache_dir(), 'bench_fresh')
    os.environ['CABLE_BALANCE_PLANNER_CACHE'] = cache
    t0 = time.perf_counter()
    compiled = codegen.compile_functions(list(vm.values()), f'cbp_bench_{time.time_ns()}')
    build_c = time.perf_counter() - t0
    print(f'{"CasADi SX, compiled C (-O2)":34s} {build_c + build_vm:9.3f} '
          f'{timed(lambda: compiled["f"](y, mc, theta)) * 1e3:8.3f} '
          f'{timed(lambda: compiled["f_jac"](y, mc, theta)) * 1e3:8.3f}')
    try:
        import sympy  # noqa: F401
    except ImportError:
        print('SymPy: not installed (pip install sympy) - skipped')
        return
    queue = multiprocessing.Queue()
    child = multiprocessing.Process(target=_sympy_row, args=(queue,))
    child.start()
    child.join(limit)
    name = 'SymPy + lambdify(cse=True), NumPy'
    if child.is_alive():
        child.terminate()
        print(f'{name:34s} not built within {limit:g} s (see the stages on stderr)')
        return
    build_s, f_s, jac_s = queue.get()
    print(f'{name:34s} {build_s:9.3f} {f_s * 1e3:8.3f} {jac_s * 1e3:8.3f}')


if __name__ == '__main__':
    main()
