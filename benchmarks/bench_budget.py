"""
Do time budgets hold? The wall time of every `plan` call against its budget (issue 23).

Run from the repository root::

    .venv/bin/python benchmarks/bench_budget.py [--paper 40] [--four 20] [--six 20]
        [--seed 7] [--budget 2.0] [--modes fixed balanced]

Over the robustness benchmark's seeded tasks (`bench_robustness.tasks`: the paper robot, a
four-cable and a six-cable robot, tf log-uniform from 0.2 s to 30 s, the default limits),
every task is planned in each mode with ``time_budget`` = `--budget`, once with the default
solver options and once with ``solver.initial_nodes`` and ``solver.max_nodes`` at the
largest values the parameters file allows (`ranges.RANGES`). The bound is budget x 1.2 +
0.1 s (the budget starts once the compiled model is loaded: each robot is warmed up first,
so no compile falls inside a call). It prints, per set and option, the worst wall time,
its ratio to the bound, and every call over the bound; the exit code is 1 if any call was.
"""

import argparse
import os
import sys
import time

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.planning import worker
from cable_balance_planner.core.planning.ranges import RANGES
from cable_balance_planner.core.planning.warmup import prepare_solvers

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_robustness import SETS, tasks  # noqa: E402, I100

SLACK_FACTOR, SLACK_S = 1.2, 0.1


def bound(budget):
    """Return the wall time a call with `budget` must stay within, s."""
    return budget * SLACK_FACTOR + SLACK_S


def run(name, count, seed, budget, modes, options, label):
    """Plan one set; print the worst call; return the calls over the bound."""
    anchors, z_top = SETS[name]
    robot = RobotParameters(anchors=anchors)
    prepare_solvers(robot)      # every library and coarse NLP built before the timing
    worker.wait_ready(robot)
    worst, over, statuses = (0.0, None), [], {}
    for mode in modes:
        for k, (a, b, tf) in enumerate(tasks(anchors, count, seed, z_top)):
            t0 = time.perf_counter()
            result = plan(a, b, tf, mode=mode, robot=robot, compare=False,
                          time_budget=budget, **options)
            wall = time.perf_counter() - t0
            statuses[result.status] = statuses.get(result.status, 0) + 1
            if wall > worst[0]:
                worst = (wall, (mode, k, tf, result.status))
            if wall > bound(budget):
                over.append((name, label, mode, k, tf, wall, result.status))
    wall, (mode, k, tf, status) = worst
    print(f'{name:5s} {label:9s} {len(modes) * count} calls: worst {wall:.3f} s '
          f'({wall / bound(budget):.2f} of the bound {bound(budget):.2f} s; {mode} task {k}, '
          f'tf {tf:.3f} s, {status}); over the bound: {len(over)}; statuses {statuses}',
          flush=True)
    return over


def main():
    """Run the benchmark; return 1 if a call exceeded its bound."""
    parser = argparse.ArgumentParser(description='Wall time of plan calls against budgets.')
    parser.add_argument('--paper', type=int, default=40)
    parser.add_argument('--four', type=int, default=20)
    parser.add_argument('--six', type=int, default=20)
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--budget', type=float, default=2.0)
    parser.add_argument('--modes', nargs='+', default=['fixed', 'balanced'])
    args = parser.parse_args()
    largest = {'initial_nodes': RANGES['solver.initial_nodes'][1],
               'max_nodes': RANGES['solver.max_nodes'][1]}
    over = []
    for options, label in (({}, 'defaults'), (largest, 'max nodes')):
        for name in SETS:
            count = getattr(args, name)
            if count > 0:
                over += run(name, count, args.seed, args.budget, args.modes, options, label)
    for name, label, mode, k, tf, wall, status in over:
        print(f'  over: {name} {label} {mode} task {k}, tf {tf:.3f} s: {wall:.3f} s '
              f'({status})')
    return 1 if over else 0


if __name__ == '__main__':
    sys.exit(main())
