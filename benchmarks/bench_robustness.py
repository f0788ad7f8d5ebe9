"""
Robustness of the planner on seeded random tasks, with the default limits (issue 9).

Run from the repository root::

    .venv/bin/python benchmarks/bench_robustness.py [--paper 300] [--four 100] [--six 100]
        [--seed 7] [--verify] [--limits-off] [--skip K] [--mode fixed|balanced|both]

Task sets (reproducible from the seed): the paper robot with start and goal anywhere in the
anchors' hull shrunk by 10 % and z from 0.3 m to 1.45 m (the anchors are at 1.5 m), a
four-cable robot (anchors at (+-1, +-1, 1.6) m) and a six-cable robot (a hexagon of radius
1.2 m at 1.6 m), z up to 1.5 m for those; tf log-uniform from 0.2 s to 30 s. Every task is
planned in both modes with the default options (time budget 2 s) and the default limits
(T >= 0, z >= 0), and counted as

- success: a plan that keeps every limit;
- infeasible: the planner says no motion within the limits exists in tf; with --verify the
  independent direct method of test/direct_reference.py is asked too (confirmed when it
  finds no feasible motion either);
- with --verify, every balanced success is checked against that direct method multi-started
  in the masses (`DIRECT_STARTS`: its own start, the best of a coarse screen from the
  least-squares masses, 1 kg and none; then none and heavy masses on every cable, the
  heavy value being counterweight_max, or where that is unbounded (the default) twice the
  largest mass of the first solve and at least the end-effector mass; the extra starts
  get `EXTRA_START_ITERATIONS` IPOPT iterations; a line per task as it is verified): a
  success whose J exceeds the direct method's best by more than `VERIFY_TOL` (relative) counts as a
  failure, unless the excess is within the plan's objective floor (J - J_direct at most
  1e-6 of the unbalanced minimum-jerk effort: the tolerance to which balanced mode claims
  optimality, where both J are ~0 and a relative excess means nothing); the worst excess
  beyond the floor is printed, and for each such failure the excess as a fraction of the
  unbalanced optimum J_unb (the scale of the certified gap J / J_unb);
- approximate: balanced mode's verified plan whose counterweights are not proven the best
  (printed with its certified gap and why); not counted as answered;
- failed: any other status.

It prints, per set and mode, the counts, the share answered correctly (success, or a
confirmed infeasible; without --verify every 'infeasible' counts as answered), median and
p99 solve times, and every failure. ``--limits-off`` plans the paper's unconstrained problem
(every limit switched off) instead: the fast path alone.
"""

import argparse
import math
import os
import sys

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.planning import worker
from cable_balance_planner.core.planning.outcome import objective_floor
from cable_balance_planner.core.planning.problem import build_problem, check_request, make_options
from cable_balance_planner.core.planning.warmup import prepare_solvers
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
import direct_reference as ref  # noqa: E402, I100

SETS = {
    'paper': (tuple(map(tuple, ref.paper_anchors())), 1.45),
    'four': (((1.0, 1.0, 1.6), (-1.0, 1.0, 1.6), (-1.0, -1.0, 1.6), (1.0, -1.0, 1.6)), 1.5),
    'six': (tuple((1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
                  for k in range(6)), 1.5),
}


def tasks(anchors, count, seed, z_top):
    """Yield `count` seeded (start, goal, tf) in the hull shrunk by 10 %, 0.3 <= z <= z_top."""
    rng = np.random.default_rng(seed)
    xy = np.asarray(anchors)[:, :2]
    centre = xy.mean(axis=0)
    for _ in range(count):
        ends = []
        for _ in range(2):
            w = rng.dirichlet([1.0] * len(xy))
            ends.append(np.append(centre + 0.9 * (w @ xy - centre), rng.uniform(0.3, z_top)))
        yield ends[0], ends[1], float(np.exp(rng.uniform(np.log(0.2), np.log(30.0))))


# Start masses of the verifying direct method, as fractions of the heavy value (None: its
# own start, screened from the least-squares masses of the minimum-jerk move, 1 kg and 0).
DIRECT_STARTS = (None, 0.0, 1.0)
# A balanced success may exceed the direct method's best J by this much (relative).
VERIFY_TOL = 1e-3


# IPOPT iterations of the extra starts (the first has the default 3000): on slow moves a
# start far from any minimum can grind for 20 minutes; one that needs more is dropped.
EXTRA_START_ITERATIONS = 300


def direct(robot, a, b, tf, mode, initial_counterweights=None, max_iter=3000):
    """Solve the task by the independent direct method with the robot's limits."""
    return ref.solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                            robot.damping, robot.gravity, a, b, tf,
                            counterweights=np.zeros(robot.n_cables) if mode == 'fixed'
                            else None, mc_upper=robot.counterweight_max,
                            initial_counterweights=initial_counterweights,
                            min_tension=robot.min_tension, max_tension=robot.max_tension,
                            max_torque=np.array(robot.max_torque),
                            min_height=robot.min_height, n_intervals=60, tol=1e-8,
                            max_iter=max_iter)


def direct_feasible(robot, a, b, tf, mode):
    """Whether the direct method finds a motion within the robot's limits."""
    return bool(direct(robot, a, b, tf, mode).success)


def direct_best(robot, a, b, tf):
    """Return the lowest balanced J of the direct method over `DIRECT_STARTS` (or None)."""
    best, heavy = None, robot.counterweight_max
    for share in DIRECT_STARTS:
        mc0 = None if share is None else np.full(robot.n_cables, share * heavy)
        sol = direct(robot, a, b, tf, 'balanced', mc0,
                     max_iter=3000 if share is None else EXTRA_START_ITERATIONS)
        if sol.success and (best is None or sol.objective < best.objective):
            best = sol
        if not math.isfinite(heavy):
            # unbounded masses: heavy is twice the first solve's largest mass (>= m)
            first = np.max(sol.counterweights) if sol.success else robot.mass
            heavy = max(2.0 * float(first), robot.mass)
    return best


def unbalanced_optimum(robot, a, b, tf):
    """Return J_unb of the task (a fixed-mode plan with every mass zero, 30 s; or None)."""
    result = plan(a, b, tf, mode='fixed', robot=robot, compare=False, time_budget=30.0)
    return result.objective if result.success else None


def objective_floor_of(robot, a, b, tf):
    """Return the objective floor of the balanced task, (N m)^2 s (`outcome.objective_floor`)."""
    ends, tf, _ = check_request(robot, a, b, tf, 'balanced', None, None)
    return objective_floor(build_problem(robot, ends, tf, 'balanced', None, make_options({})))


def verify_balanced(robot, a, b, tf, result):
    """
    Return (J - J_direct) / J_direct of a balanced success, and whether within the floor.

    (None, False) when the direct method found no solution.
    """
    best = direct_best(robot, a, b, tf)
    if best is None:
        return None, False
    excess = result.objective - best.objective
    return (float(excess / max(best.objective, 1e-300)),
            bool(excess <= objective_floor_of(robot, a, b, tf)))


def run_set(name, count, seed, verify, limits_off, skip=0, modes=('fixed', 'balanced')):
    """Plan one task set in `modes` (tasks `skip` to `count` - 1); print its summary."""
    anchors, z_top = SETS[name]
    robot = RobotParameters(anchors=anchors)
    if limits_off:
        robot = robot.without_limits()
    prepare_solvers(robot)      # the compiled models and every coarse NLP: no build is timed
    worker.wait_ready(robot)    # and the worker's (J_unb, the second path of slow moves)
    plan(*next(tasks(anchors, 1, seed, z_top)), robot=robot, compare=False)   # warm-up
    rows = []
    for mode in modes:
        times, counts, failures = [], {'success': 0, 'infeasible': 0, 'confirmed': 0,
                                       'approximate': 0, 'failed': 0, 'verified': 0,
                                       'within_floor': 0}, []
        worst = None
        for k, (a, b, tf) in enumerate(tasks(anchors, count, seed, z_top)):
            if k < skip:
                continue
            result = plan(a, b, tf, mode=mode, robot=robot, compare=False)
            times.append(result.solve_time_ms)
            if result.success:
                counts['success'] += 1
                if verify and mode == 'balanced':
                    excess, floored = verify_balanced(robot, a, b, tf, result)
                    print(f'      verified task {k} (tf {tf:.2f} s, J {result.objective:.6g}): '
                          + ('no direct solution' if excess is None else
                             f'excess {excess:.2e}{" (within the floor)" if floored else ""}'),
                          flush=True)
                    if excess is not None:
                        counts['verified'] += 1
                        if excess > VERIFY_TOL and floored:
                            counts['within_floor'] += 1
                            excess = 0.0
                        if worst is None or excess > worst[0]:
                            worst = (excess, k, result.objective)
                        if excess > VERIFY_TOL:
                            counts['success'] -= 1
                            counts['failed'] += 1
                            J_unb = unbalanced_optimum(robot, a, b, tf)
                            scale = ('' if not J_unb else
                                     f' ({excess * result.objective / (1.0 + excess) / J_unb:.1e} '
                                     'of J_unb)')
                            failures.append((k, tf, a, b, f'success with J '
                                             f'{result.objective:.6g}, {excess:.2e} above '
                                             f"the direct method's best{scale}"))
            elif result.status == 'infeasible':
                counts['infeasible'] += 1
                if verify and not direct_feasible(robot, a, b, tf, mode):
                    counts['confirmed'] += 1
                elif verify:
                    failures.append((k, tf, a, b, 'infeasible, but the direct method '
                                     'found a feasible motion'))
            elif result.status == 'approximate':
                # a verified plan whose masses are not proven best: why, and its gap
                counts['approximate'] += 1
                why = result.message.split('not proven the best: ')[-1]
                failures.append((k, tf, a, b, f'approximate (gap {result.balance_gap}): '
                                 f'{why[:110]}'))
            else:
                counts['failed'] += 1
                failures.append((k, tf, a, b, f'{result.status}: {result.message[:90]}'))
        answered = counts['success'] + (counts['confirmed'] if verify
                                        else counts['infeasible'])
        q = np.percentile(times, [50, 99])
        confirmed = f' ({counts["confirmed"]} confirmed)' if verify else ''
        planned = count - skip
        print(f'{name:5s} {mode:8s} {planned} tasks: {counts["success"]} success, '
              f'{counts["infeasible"]} infeasible{confirmed}, {counts["approximate"]} '
              f'approximate, {counts["failed"]} failed; '
              f'answered {100.0 * answered / planned:.1f} %; solve ms median {q[0]:.0f}, '
              f'p99 {q[1]:.0f}', flush=True)
        if worst is not None:
            print(f'      verified {counts["verified"]} balanced successes against the '
                  f'direct method ({len(DIRECT_STARTS)} starts in the masses): worst J '
                  f'excess {worst[0]:.2e} (task {worst[1]}, J {worst[2]:.6g}); '
                  f'{counts["within_floor"]} more than {VERIFY_TOL:g} above it but within '
                  'the objective floor', flush=True)
        for k, tf, a, b, what in failures:
            print(f'      task {k}: {np.round(a, 4).tolist()} -> {np.round(b, 4).tolist()}, '
                  f'tf {tf:.4f} s: {what}', flush=True)
        rows.append((name, mode, counts, answered, q))
    return rows


def main():
    """Run the benchmark and print the summary."""
    parser = argparse.ArgumentParser(description='Robustness on seeded random tasks.')
    parser.add_argument('--paper', type=int, default=300)
    parser.add_argument('--four', type=int, default=100)
    parser.add_argument('--six', type=int, default=100)
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--verify', action='store_true',
                        help='check every infeasible answer and every balanced success '
                             'with the direct method')
    parser.add_argument('--limits-off', action='store_true',
                        help='plan the unconstrained problem (the fast path alone)')
    parser.add_argument('--skip', type=int, default=0,
                        help='start at task SKIP of each set (to resume a long --verify run)')
    parser.add_argument('--mode', choices=('fixed', 'balanced', 'both'), default='both')
    args = parser.parse_args()
    modes = ('fixed', 'balanced') if args.mode == 'both' else (args.mode,)
    for name in SETS:
        count = getattr(args, name)
        if count > args.skip:
            run_set(name, count, args.seed, args.verify, args.limits_off, args.skip, modes)


if __name__ == '__main__':
    main()
