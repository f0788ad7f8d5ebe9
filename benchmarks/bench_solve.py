"""
Benchmark the indirect solver against its finite-difference twin and a direct method.

Run from the repository root (after ``pip install '.[ros,test]'``)::

    .venv/bin/python benchmarks/bench_solve.py [--repeat 21]

For the paper's two paths in both modes it prints the median wall time of repeated solves
of (a) this solver (``plan(..., compare=False)``: exact compiled Jacobians), (b) the same
BVP and pipeline with SciPy's finite-difference Jacobians (``exact_jacobians=False``) and
(c) a direct method of the kind a user would otherwise pick: CasADi + IPOPT multiple
shooting with N = 200 intervals, tol 1e-8 (``test/direct_reference.py``), each with its
objective and counterweights. Accuracy is measured against a converged reference (this
solver at tol 1e-8). Ratios are taken within the same run, since these machines are noisy.
Peak memory is the tracemalloc peak of one solve (Python and NumPy allocations).
"""

import argparse
import os
import statistics
import sys
import time
import tracemalloc

from cable_balance_planner import paper_robot, plan
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
from direct_reference import solve_direct  # noqa: E402, I100

PATHS = {
    'path1': ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0),
    'path2': ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0),
}


def median_time(fn, repeat):
    """Return (median seconds, last result) of `repeat` calls of fn."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def direct(path, mode):
    """Solve with the direct reference, N = 200, tol 1e-8."""
    robot = paper_robot()
    start, goal, tf = path
    return solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                        robot.damping, robot.gravity, start, goal, tf,
                        counterweights=np.zeros(3) if mode == 'fixed' else None,
                        n_intervals=200, tol=1e-8)


def peak_memory_mb(fn):
    """Return the tracemalloc peak of one call, MB."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main():
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeat', type=int, default=21, help='solves per median of (a)')
    parser.add_argument('--repeat-slow', type=int, default=5, help='solves per median of b, c')
    args = parser.parse_args()
    header = (f'{"case":16s} {"method":22s} {"median ms":>10s} {"objective":>10s} '
              f'{"rel. err J":>10s} {"max |dmc| kg":>12s} {"speed-up":>9s}')
    print(header)
    print('-' * len(header))
    for name, path in PATHS.items():
        for mode in ('balanced', 'fixed'):
            plan(*path, mode=mode, compare=False)           # warm-up: build, load, caches
            ref = plan(*path, mode=mode, compare=False, tol=1e-8)
            rows = []
            t_a, a = median_time(lambda: plan(*path, mode=mode, compare=False), args.repeat)
            rows.append(('(a) indirect, exact', t_a, a.objective, a.counterweights))
            t_b, b = median_time(lambda: plan(*path, mode=mode, compare=False,
                                              exact_jacobians=False), args.repeat_slow)
            rows.append(('(b) indirect, FD jac', t_b, b.objective, b.counterweights))
            t_c, c = median_time(lambda: direct(path, mode), max(1, args.repeat_slow // 2))
            rows.append(('(c) direct IPOPT N=200', t_c, c.objective, c.counterweights))
            for method, t, J, mc in rows:
                print(f'{name + " " + mode:16s} {method:22s} {t * 1e3:10.1f} {J:10.6f} '
                      f'{abs(J / ref.objective - 1):10.1e} '
                      f'{np.max(np.abs(mc - ref.counterweights)):12.1e} {t / t_a:8.1f}x')
            memory = peak_memory_mb(lambda: plan(*path, mode=mode, compare=False))
            print(f'{"":16s} peak memory of one solve (a): {memory:.2f} MB (tracemalloc); '
                  f'{a.iterations} iterations, {a.nodes} nodes')
    print('\nspeed-up: median time of the method / median time of (a), same case, same run')


if __name__ == '__main__':
    main()
