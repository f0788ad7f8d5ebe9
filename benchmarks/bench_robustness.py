"""
Convergence of the automatic initial guess on seeded random tasks.

Run from the repository root::

    .venv/bin/python benchmarks/bench_robustness.py [--tasks 300] [--seed 7]

Draws rest-to-rest tasks inside the paper robot's workspace (start and goal inside 80 % of
the anchor triangle, z from 0.2 m to 1.3 m, motion times log-uniform from 0.3 s to 3 s),
plans each in both modes with the default options (time budget 2 s), and prints how many
converged, the solve-time distribution, and every failure.
"""

import argparse
import statistics

from cable_balance_planner import paper_robot, plan
import numpy as np


def tasks(count, seed):
    """Yield `count` seeded (start, goal, tf)."""
    rng = np.random.default_rng(seed)
    P = paper_robot().P[:, :2]
    for _ in range(count):
        a, b = (np.append(0.8 * rng.dirichlet([2.0] * 3) @ P, rng.uniform(0.2, 1.3))
                for _ in range(2))
        yield a, b, float(np.exp(rng.uniform(np.log(0.3), np.log(3.0))))


def main():
    """Run the benchmark and print the summary."""
    parser = argparse.ArgumentParser(description='Convergence on random tasks.')
    parser.add_argument('--tasks', type=int, default=300)
    parser.add_argument('--seed', type=int, default=7)
    args = parser.parse_args()
    plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, compare=False)     # warm-up
    for mode in ('balanced', 'fixed'):
        times, failures, bounded = [], [], 0
        for k, (a, b, tf) in enumerate(tasks(args.tasks, args.seed)):
            result = plan(a, b, tf, mode=mode, compare=False)
            times.append(result.solve_time_ms)
            bounded += bool(result.active_bounds)
            if not result.success:
                failures.append((k, tf, float(np.linalg.norm(b - a)), result.status))
        q = np.percentile(times, [50, 90, 99])
        print(f'{mode:9s} converged {args.tasks - len(failures)}/{args.tasks}'
              f'{f", {bounded} with masses at a bound" if mode == "balanced" else ""}; '
              f'solve ms median {q[0]:.1f}, p90 {q[1]:.1f}, p99 {q[2]:.1f}, '
              f'max {max(times):.0f}, mean {statistics.mean(times):.1f}')
        for k, tf, distance, status in failures:
            print(f'          failed: task {k}, tf {tf:.2f} s, move {distance:.2f} m: {status}')


if __name__ == '__main__':
    main()
