"""
Solve time and outcome of the coarse direct solve (`core.direct.solve_coarse`).

Run from the repository root::

    .venv/bin/python benchmarks/bench_coarse.py [--tasks 30] [--seed 11] [--intervals 30]

Draws seeded rest-to-rest tasks for three robots - the paper's (n = 3), a four-cable robot
with anchors at (+-1, +-1, 1.6) m and a six-cable hexagon of radius 1.2 m at 1.6 m -
with start and goal inside the anchors' hull shrunk by 10 %, z from 0.3 m to 0.05 m
below the anchors and tf log-uniform from 0.2 s to 30 s (``--z``, ``--tf`` change them;
``--z 1.3 -0.05 --robots paper`` is the near-top set of issue 9), and solves each in fixed mode
(mc = 0) and balanced mode with the default limits (min_tension 0 N, the floor at 0 m).
Prints, per robot and mode, how many tasks ended 'success', 'infeasible' and 'failed',
and the median, p90 and largest solve time (the NLPs are built before timing); first the
median of ten solves of the paper's two paths (tf = 1 s). No ROS.
"""

import argparse
import math

from cable_balance_planner.core.direct.direct import solve_coarse
from cable_balance_planner.core.model.robot import paper_robot, RobotParameters
import numpy as np


def robots():
    """Return the three robots of the benchmark, by name."""
    hexagon = tuple((1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
                    for k in range(6))
    return {'paper (n=3)': paper_robot(),
            'square (n=4)': RobotParameters(anchors=((1, 1, 1.6), (-1, 1, 1.6),
                                                     (-1, -1, 1.6), (1, -1, 1.6))),
            'hexagon (n=6)': RobotParameters(anchors=hexagon)}


def tasks(robot, count, seed, z_range=(0.3, -0.05), tf_range=(0.2, 30.0)):
    """
    Return `count` seeded (start, goal, tf) inside the robot's workspace.

    z is uniform in `z_range` (a value <= 0 counts from the lowest anchor height), tf
    log-uniform in `tf_range`.
    """
    rng = np.random.default_rng(seed)
    P = robot.P
    z_anchor = float(np.min(P[:, 2]))
    z_low, z_top = (z if z > 0.0 else z_anchor + z for z in z_range)
    out = []
    while len(out) < count:
        points = []
        for _ in range(2):
            xy = 0.9 * rng.dirichlet([1.0] * len(P)) @ P[:, :2]
            points.append(np.append(xy, rng.uniform(z_low, z_top)))
        try:
            a, b = (robot.check_position(p) for p in points)
        except ValueError:
            continue
        out.append((a, b, float(np.exp(rng.uniform(*np.log(tf_range))))))
    return out


def paper_paths(intervals, repeat=10):
    """Print the median solve time of the paper's Path 1 and Path 2, limits on and off."""
    paths = {'Path 1': ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3)),
             'Path 2': ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2))}
    robot = paper_robot()
    for name, (a, b) in paths.items():
        for limits in (False, True):
            for mode in ('fixed', 'balanced'):
                mc = np.zeros(3) if mode == 'fixed' else None
                solve_coarse(robot, a, b, 1.0, mc_fixed=mc, limits=limits,
                             intervals=intervals)
                runs = [solve_coarse(robot, a, b, 1.0, mc_fixed=mc, limits=limits,
                                     intervals=intervals) for _ in range(repeat)]
                times = [r.solve_time_ms for r in runs]
                print(f'{name} {mode:8s} limits {"on " if limits else "off"}: '
                      f'{runs[0].status}, J = {runs[0].objective:.4f}, '
                      f'{runs[0].iterations} IPOPT iterations, median '
                      f'{np.median(times):.1f} ms')


def main():
    """Run the benchmark and print the summary."""
    parser = argparse.ArgumentParser(description='Coarse direct solve on random tasks.')
    parser.add_argument('--tasks', type=int, default=30)
    parser.add_argument('--seed', type=int, default=11)
    parser.add_argument('--intervals', type=int, default=30)
    parser.add_argument('--z', type=float, nargs=2, default=(0.3, -0.05),
                        help='z range, m (<= 0: below the lowest anchor)')
    parser.add_argument('--tf', type=float, nargs=2, default=(0.2, 30.0),
                        help='range of the log-uniform motion time, s')
    parser.add_argument('--robots', nargs='+', default=None,
                        help='subset of: paper square hexagon')
    parser.add_argument('--verify', action='store_true',
                        help='re-solve every infeasible task with twice the intervals')
    parser.add_argument('--skip-paths', action='store_true',
                        help="skip the timing of the paper's paths")
    args = parser.parse_args()
    if not args.skip_paths:
        paper_paths(args.intervals)
    for name, robot in robots().items():
        if args.robots and name.split()[0] not in args.robots:
            continue
        n = robot.n_cables
        # build every NLP of this robot before timing (fixed, balanced, least violation)
        solve_coarse(robot, (0.0, 0.0, 0.8), (0.1, 0.0, 0.8), 0.05, mc_fixed=np.zeros(n),
                     intervals=args.intervals)
        for mode in ('fixed', 'balanced'):
            counts = {'success': 0, 'infeasible': 0, 'failed': 0}
            times, failed, disagree = [], [], []
            draws = tasks(robot, args.tasks, args.seed, args.z, args.tf)
            for k, (a, b, tf) in enumerate(draws):
                result = solve_coarse(robot, a, b, tf, intervals=args.intervals,
                                      mc_fixed=np.zeros(n) if mode == 'fixed' else None)
                counts[result.status] += 1
                times.append(result.solve_time_ms)
                if args.verify and result.status == 'infeasible':
                    fine = solve_coarse(robot, a, b, tf, intervals=2 * args.intervals,
                                        mc_fixed=np.zeros(n) if mode == 'fixed' else None)
                    if fine.status != 'infeasible':
                        disagree.append(f'task {k}: tf {tf:.4g} s: {fine.status} with '
                                        f'{2 * args.intervals} intervals')
                if result.status == 'failed':
                    failed.append(f'task {k}: {np.round(a, 4).tolist()} -> '
                                  f'{np.round(b, 4).tolist()}, tf {tf:.4g} s: '
                                  f'{result.message}')
            q = np.percentile(times, [50, 90])
            print(f'{name:14s} {mode:8s} success {counts["success"]:3d}, infeasible '
                  f'{counts["infeasible"]:3d}, failed {counts["failed"]:3d} of {args.tasks}; '
                  f'solve ms median {q[0]:.0f}, p90 {q[1]:.0f}, max {max(times):.0f}')
            for line in failed:
                print('    failed', line)
            if args.verify:
                print(f'    infeasible also with {2 * args.intervals} intervals: '
                      f'{counts["infeasible"] - len(disagree)} of {counts["infeasible"]}')
            for line in disagree:
                print('    not infeasible', line)


if __name__ == '__main__':
    main()
