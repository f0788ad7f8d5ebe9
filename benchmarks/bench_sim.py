"""
Plans executed in the MuJoCo simulator on seeded random tasks, with the default limits.

Run from the repository root::

    .venv/bin/python benchmarks/bench_sim.py [--tasks 25] [--seed 19] [--open-loop]

Task sets (reproducible from the seed): the paper robot and a four-cable robot (anchors at
(+-1, +-1, 1.6) m), start and goal anywhere in the anchors' hull shrunk by 10 % with z from
0.3 m to 1.45 m, tf log-uniform from 0.5 s to 3 s. Every task is planned in both modes
with the default options and limits (T >= 0, z >= 0); every successful plan is executed by
`cable_balance_planner.sim.simulate` with the default driver gains (``--open-loop``: feed-
forward only). The table gives, per set and mode, the successful plans, the tracking error
(largest over each motion: its median and maximum over the tasks), the end-point error,
the largest tension error (N, and relative to max(|T_plan|, 10 N): the 1 % / 0.1 N
criterion), and the tasks with slack events or saturated motors. Every task with a slack
event is listed. ``--min-tension T`` plans with robot.min_tension = T instead of 0.
"""

import argparse
from dataclasses import replace
import time

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.sim import simulate
import numpy as np

SETS = {
    'paper': RobotParameters(),
    'four': RobotParameters(anchors=((1.0, 1.0, 1.6), (-1.0, 1.0, 1.6), (-1.0, -1.0, 1.6),
                                     (1.0, -1.0, 1.6))),
}


def tasks(robot, count, seed):
    """Yield `count` seeded (start, goal, tf) in the hull shrunk by 10 %, 0.3 <= z <= 1.45."""
    rng = np.random.default_rng(seed)
    xy = robot.P[:, :2]
    centre = xy.mean(axis=0)
    for _ in range(count):
        ends = []
        for _ in range(2):
            w = rng.dirichlet([1.0] * len(xy))
            ends.append(np.append(centre + 0.9 * (w @ xy - centre), rng.uniform(0.3, 1.45)))
        yield ends[0], ends[1], float(np.exp(rng.uniform(np.log(0.5), np.log(3.0))))


def run_set(name, count, seed, open_loop, min_tension):
    """Plan and execute one task set in both modes; return one table row per mode."""
    robot = replace(SETS[name], min_tension=min_tension)
    rows, slack = [], []
    for mode in ('fixed', 'balanced'):
        runs, planned = [], 0
        for k, (a, b, tf) in enumerate(tasks(robot, count, seed)):
            result = plan(a, b, tf, mode=mode, robot=robot, compare=False)
            if not result.success:
                continue
            planned += 1
            run = simulate(result, feedback=not open_loop)
            runs.append(run)
            if run.slack_events:
                slack.append((name, mode, k, tf, run.slack_events[:3]))
        err = np.array([r.max_position_error for r in runs])
        rows.append({
            'set': name, 'n': robot.n_cables, 'mode': mode, 'tasks': count, 'plans': planned,
            'err_p50': np.median(err) * 1e3, 'err_max': np.max(err) * 1e3,
            'end_p50': np.median([r.end_position_error for r in runs]) * 1e3,
            'dT_max': max(r.max_tension_error for r in runs),
            'dT_rel': max(r.max_relative_tension_error for r in runs) * 100.0,
            'agree': sum(r.tensions_agree for r in runs),
            'slack': sum(bool(r.slack_events) for r in runs),
            'saturated': sum(bool(r.saturated.any()) for r in runs)})
    return rows, slack


def main():
    """Run the benchmark and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--tasks', type=int, default=25, help='tasks per robot')
    parser.add_argument('--seed', type=int, default=19)
    parser.add_argument('--open-loop', action='store_true', help='feed-forward only')
    parser.add_argument('--min-tension', type=float, default=0.0,
                        help='robot.min_tension of the plans, N (default the default, 0)')
    args = parser.parse_args()
    start = time.perf_counter()
    rows, slack = [], []
    for name in SETS:
        set_rows, set_slack = run_set(name, args.tasks, args.seed, args.open_loop,
                                      args.min_tension)
        rows += set_rows
        slack += set_slack
    print(f'# {"open loop" if args.open_loop else "default gains"}, seed {args.seed}, '
          f'min_tension {args.min_tension:g} N, {time.perf_counter() - start:.0f} s')
    print('| robot | n | mode | tasks | plans | track p50 (mm) | track max (mm) | '
          'end p50 (mm) | |dT| max (N) | dT rel max (%) | T within 1 %/0.1 N | slack | '
          'saturated |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|---|')
    for r in rows:
        print(f"| {r['set']} | {r['n']} | {r['mode']} | {r['tasks']} | {r['plans']} | "
              f"{r['err_p50']:.4f} | {r['err_max']:.4f} | {r['end_p50']:.4f} | "
              f"{r['dT_max']:.3f} | {r['dT_rel']:.2f} | {r['agree']}/{r['plans']} | "
              f"{r['slack']} | {r['saturated']} |")
    for name, mode, k, tf, events in slack:
        print(f'slack: {name} {mode} task {k} (tf {tf:.2f} s): {events}')


if __name__ == '__main__':
    main()
