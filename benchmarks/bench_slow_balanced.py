"""
Slow balanced moves: an answer within the default budget, a certified one with a larger one.

Run from the repository root::

    .venv/bin/python benchmarks/bench_slow_balanced.py [--tasks 40] [--seed 11]
        [--budget 2] [--long-budget 30]

A seeded set of tasks on the paper robot with the default limits: start and goal anywhere
in the anchors' hull shrunk by 10 %, z from 0.3 m to 1.45 m (`bench_robustness.tasks`'s
rule), tf log-uniform from 10 s to 30 s. Every task is planned in balanced mode twice,
with ``time_budget`` = `--budget` (the node's default, 2 s) and = `--long-budget`. It
prints, per budget, the statuses, the certified gap J / J_unb (`balance_gap`: median and
largest) and the solve times, and every answer that is not a 'success'. Where the plan's
own unbalanced solve did not finish within its budget (its gap is None), J_unb comes from
a fixed-mode plan with all masses zero and the long budget, and the row says how many.
"""

import argparse
import time

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.planning import worker
from cable_balance_planner.core.planning.warmup import prepare_solvers
import numpy as np


def tasks(robot, count, seed, tf_range=(10.0, 30.0), z_range=(0.3, 1.45)):
    """Yield `count` seeded (start, goal, tf) in the hull shrunk by 10 %."""
    rng = np.random.default_rng(seed)
    xy = robot.P[:, :2]
    centre = xy.mean(axis=0)
    lo, hi = np.log(tf_range[0]), np.log(tf_range[1])
    for _ in range(count):
        ends = []
        for _ in range(2):
            w = rng.dirichlet([1.0] * len(xy))
            ends.append(np.append(centre + 0.9 * (w @ xy - centre), rng.uniform(*z_range)))
        yield ends[0], ends[1], float(np.exp(rng.uniform(lo, hi)))


def unbalanced_effort(robot, a, b, tf, budget):
    """Return J_unb of the task: the fixed-mode plan with every mass zero (None: failed)."""
    result = plan(a, b, tf, mode='fixed', robot=robot, compare=False, time_budget=budget)
    return result.objective if result.success else None


def run(robot, items, budget, long_budget):
    """Plan every task with `budget`; print the summary and every non-success."""
    counts, gaps, times, others, filled = {}, [], [], [], 0
    for k, (a, b, tf) in enumerate(items):
        t0 = time.perf_counter()
        result = plan(a, b, tf, robot=robot, time_budget=budget)
        times.append(time.perf_counter() - t0)
        counts[result.status] = counts.get(result.status, 0) + 1
        gap = result.balance_gap
        if gap is None and result.objective is not None and np.isfinite(result.objective):
            J_unb = unbalanced_effort(robot, a, b, tf, long_budget)
            if J_unb:
                gap, filled = result.objective / J_unb, filled + 1
        if gap is not None:
            gaps.append(gap)
        if result.status != 'success':
            others.append((k, tf, result.status, gap, result.message[:160]))
    q = np.percentile(times, [50, 100])
    gap_text = (f'gap median {np.median(gaps):.2e}, max {np.max(gaps):.2e} over '
                f'{len(gaps)} ({filled} with J_unb from a separate solve)' if gaps
                else 'no gap')
    print(f'budget {budget:g} s, {len(items)} tasks: '
          + ', '.join(f'{v} {s}' for s, v in sorted(counts.items()))
          + f'; {gap_text}; wall s median {q[0]:.2f}, max {q[1]:.2f}', flush=True)
    for k, tf, status, gap, message in others:
        gap_text = 'None' if gap is None else f'{gap:.2e}'
        print(f'      task {k} (tf {tf:.2f} s): {status}, gap {gap_text}: {message}',
              flush=True)


def main():
    """Run the benchmark and print its summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--tasks', type=int, default=40)
    parser.add_argument('--seed', type=int, default=11)
    parser.add_argument('--budget', type=float, default=2.0, help='s (the default)')
    parser.add_argument('--long-budget', type=float, default=30.0,
                        help='s (0: skip the long run; J_unb of a missing gap then with 30 s)')
    args = parser.parse_args()
    robot = RobotParameters()
    prepare_solvers(robot)
    worker.wait_ready(robot)    # the worker's J_unb and second path, built before the timing
    items = list(tasks(robot, args.tasks, args.seed))
    print(f'# paper robot, default limits, seed {args.seed}, tf 10-30 s', flush=True)
    for budget in (args.budget, args.long_budget):
        if budget > 0.0:        # --long-budget 0: the default budget alone
            run(robot, items, budget, args.long_budget or 30.0)


if __name__ == '__main__':
    main()
