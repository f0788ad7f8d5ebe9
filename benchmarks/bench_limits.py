"""
Cost of the limits: constrained solves against unconstrained ones and a direct method.

Run from the repository root (after ``pip install '.[ros,test]'``)::

    .venv/bin/python benchmarks/bench_limits.py [--repeat 7] [--random 6]

For each task it prints the median wall time of ``plan(..., compare=False)`` (a) with the
limits (some active), (b) the same task with every limit off (the paper's problem), and (c)
CasADi + IPOPT with the same limits, N = 200 intervals (``test/direct_reference.py``), with
the ratios a / b and c / a of the same run (these machines are noisy) and the objectives.
Tasks: the paper's Path 1 balanced and fixed with ``min_tension: 5`` and fixed with
``max_torque`` at 90 % of its unconstrained peak, and seeded random paper-robot tasks with
``min_tension: 5`` and a torque limit at 95 % of the peak; then the motor speed limit
``max_speed`` (issue 20) at 85 % of the unconstrained peak cable speed, with the default
``min_tension: 0``: Path 1 fixed and balanced, and ``--speed-random`` seeded tasks.
"""

import argparse
import math
import os
import sys

from cable_balance_planner import plan, RobotParameters
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
import direct_reference as ref  # noqa: E402, I100
from bench_solve import median_time  # noqa: E402, I100 (this folder: the same timing)

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
OFF = RobotParameters().without_limits()


def peak_torque(task, mode):
    """Largest |tau| of the unconstrained optimum of the task."""
    result = plan(*task, mode=mode, robot=OFF, compare=False)
    return float(np.max(np.abs(result.sample(2001).tau)))


def peak_speed(task, mode):
    """Largest |L_dot| of the unconstrained optimum of the task, m/s."""
    result = plan(*task, mode=mode, robot=OFF, compare=False)
    return float(np.max(np.abs(result.sample(2001).L_dot)))


def direct(task, mode, robot):
    """Solve with the direct reference and the robot's limits, N = 200."""
    start, goal, tf = task
    return ref.solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                            robot.damping, robot.gravity, start, goal, tf,
                            counterweights=np.zeros(3) if mode == 'fixed' else None,
                            min_tension=robot.min_tension, max_tension=robot.max_tension,
                            max_torque=np.array(robot.max_torque),
                            min_height=robot.min_height, max_speed=robot.v_max,
                            n_intervals=200, tol=1e-8)


def random_tasks(count, seed=11):
    """Seeded paper-robot tasks inside 80 % of the triangle, tf 0.55-1.5 s."""
    rng = np.random.default_rng(seed)
    xy = ref.paper_anchors()[:, :2]
    for _ in range(count):
        ends = [tuple(np.append(0.8 * rng.dirichlet([2.0] * 3) @ xy, rng.uniform(0.3, 1.2)))
                for _ in range(2)]
        yield ends[0], ends[1], float(rng.uniform(0.55, 1.5))


def main():
    """Run the benchmark and print one line per task."""
    parser = argparse.ArgumentParser(description='Cost of the limits.')
    parser.add_argument('--repeat', type=int, default=7)
    parser.add_argument('--random', type=int, default=6)
    parser.add_argument('--speed-random', type=int, default=2)
    parser.add_argument('--no-direct', action='store_true', help='skip (c)')
    parser.add_argument('--speed-only', action='store_true',
                        help='only the max_speed cases')
    parser.add_argument('--time-budget', type=float, default=None,
                        help="the plans' time budget, s (default: the planner's)")
    args = parser.parse_args()
    cases = [('path1 balanced T>=5', PATH1, 'balanced', {'min_tension': 5.0}),
             ('path1 fixed T>=5', PATH1, 'fixed', {'min_tension': 5.0}),
             ('path1 fixed tau<=90%', PATH1, 'fixed',
              {'max_torque': 0.9 * peak_torque(PATH1, 'fixed'), 'min_tension': -math.inf})]
    for k, task in enumerate(random_tasks(args.random)):
        mode = ('fixed', 'balanced')[k % 2]
        cases.append((f'random {k} {mode}', task, mode,
                      {'min_tension': 5.0, 'max_torque': 0.95 * peak_torque(task, mode)}))
    speed = [(f'path1 {mode} v<=85%', PATH1, mode) for mode in ('fixed', 'balanced')]
    for k, task in enumerate(random_tasks(args.speed_random, seed=21)):
        speed.append((f'speed random {k} ' + ('fixed', 'balanced')[k % 2], task,
                      ('fixed', 'balanced')[k % 2]))
    speed = [(name, task, mode, {'max_speed': 0.85 * peak_speed(task, mode)})
             for name, task, mode in speed]
    cases = speed if args.speed_only else cases + speed
    print(f'{"task":22s} {"limits ms":>10s} {"none ms":>8s} {"ratio":>6s} {"IPOPT ms":>9s} '
          f'{"IPOPT/lim":>9s}  J limits / J IPOPT - 1')
    budget = {} if args.time_budget is None else {'time_budget': args.time_budget}
    for name, task, mode, limits in cases:
        robot = RobotParameters(**limits)
        plan(*task, mode=mode, robot=robot, compare=False, **budget)        # warm-up
        t_lim, res = median_time(lambda: plan(*task, mode=mode, robot=robot, compare=False,
                                              **budget), args.repeat)
        t_off, _ = median_time(lambda: plan(*task, mode=mode, robot=OFF, compare=False,
                                            **budget), args.repeat)
        if args.no_direct:
            t_dir, gap = math.nan, math.nan
        else:
            t_dir, sol = median_time(lambda: direct(task, mode, robot), 1)
            gap = res.objective / sol.objective - 1.0 if sol.success else math.nan
        active = ', '.join(sorted({a['limit'] for a in res.active_limits})) or 'none'
        print(f'{name:22s} {t_lim * 1e3:10.1f} {t_off * 1e3:8.1f} {t_lim / t_off:6.1f} '
              f'{t_dir * 1e3:9.0f} {t_dir / t_lim:9.1f}  {gap:+.2e} '
              f'({res.status}, active: {active})', flush=True)


if __name__ == '__main__':
    main()
