"""
`cable-balance-plan`: offline planning from the command line, no ROS graph needed.

Exit codes: 0 success, 1 solver failure (status not 'success'), 2 bad input.
"""

import argparse
import json
import os
import sys
import time

from .console import run
from .core import fastest_time, plan
from .core.planning.config import config_from_params, load_config
from .core.planning.ranges import MAX_SAMPLES
from .core.report import format_table, limits_of, to_json_dict
from .plots import plan_name, require_matplotlib, write_figures


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message}\n')


def build_parser():
    """Return the argument parser of cable-balance-plan."""
    p = _Parser(prog='cable-balance-plan', description=(
        'Plan an optimal point-to-point motion of a suspended cable robot, with optimal '
        'counterweights (balanced mode) or given ones (fixed mode).'))
    p.add_argument('--start', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                   help='start position of the end effector, m')
    p.add_argument('--goal', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                   help='goal position of the end effector, m')
    p.add_argument('--final-time', type=float, metavar='TF',
                   help='motion time tf, s (required unless --fastest)')
    p.add_argument('--start-velocity', nargs=3, type=float, metavar=('VX', 'VY', 'VZ'),
                   help='velocity of the end effector at the start, m/s (default: at rest); '
                        'the motion ends at rest at the goal')
    p.add_argument('--fastest', action='store_true',
                   help='print the fastest motion time tf for which a plan within all limits '
                        'exists (to 1 ms), instead of planning')
    p.add_argument('--mode', choices=('balanced', 'fixed'),
                   help='balanced: optimise the counterweights; fixed: use --counterweights '
                        "(default: the config's mode)")
    p.add_argument('--counterweights', nargs='+', type=float, metavar='MC',
                   help='fixed-mode counterweights, kg, one per cable (default zeros)')
    p.add_argument('--config', metavar='YAML',
                   help="ROS 2 parameters file (default: the paper's robot, Table 1)")
    p.add_argument('--samples', type=int, default=101, metavar='N',
                   help='uniform trajectory samples in the JSON output (default 101)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--no-compare', action='store_true',
                   help='skip the unbalanced reference solve')
    p.add_argument('--plot', metavar='DIR',
                   help='also write PNG figures comparing the unbalanced and the balanced '
                        "plan of the task into DIR (needs the extra 'plot': matplotlib)")
    return p


def main(argv=None):
    """Run the offline planner; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.final_time is None and not args.fastest:
        parser.error('the following arguments are required: --final-time')
    if args.plot is not None:
        try:
            require_matplotlib()
            os.makedirs(args.plot, exist_ok=True)
        except (ImportError, OSError) as error:
            reason = error.strerror if isinstance(error, OSError) else error
            print(f'cable-balance-plan: error: --plot {args.plot}: {reason}', file=sys.stderr)
            return 2
    try:
        config = load_config(args.config) if args.config else config_from_params({})
        mode = args.mode or config.params['mode']
        counterweights = args.counterweights
        if counterweights is None and mode == 'fixed' and config.params['counterweights']:
            counterweights = config.params['counterweights']
        if not 2 <= args.samples <= MAX_SAMPLES:
            raise ValueError(f'--samples must be from 2 to {MAX_SAMPLES}, got {args.samples}')
        if args.fastest:
            if args.start_velocity is not None and any(args.start_velocity):
                raise ValueError('--fastest plans from rest: no --start-velocity')
            return print_fastest(args, mode, counterweights, config)
        result = plan(args.start, args.goal, args.final_time, mode=mode,
                      counterweights=counterweights, robot=config.robot,
                      compare=not args.no_compare, start_velocity=args.start_velocity,
                      **config.options.__dict__)
    except ValueError as error:
        print(f'cable-balance-plan: error: {error}', file=sys.stderr)
        return 2
    if args.json:
        json.dump(to_json_dict(result, args.samples), sys.stdout, allow_nan=False)
        sys.stdout.write('\n')
    else:
        print(format_table(result))
    if not result.success:
        return 1
    return 0 if args.plot is None else write_plots(args.plot, result, config)


def print_fastest(args, mode, counterweights, config):
    """Print the fastest feasible motion time of the request; return the exit code."""
    t0 = time.perf_counter()
    tf = fastest_time(args.start, args.goal, mode=mode, counterweights=counterweights,
                      robot=config.robot, **config.options.__dict__)
    elapsed = (time.perf_counter() - t0) * 1e3
    status = 'success' if tf is not None else 'infeasible'
    if args.json:
        json.dump({'status': status, 'mode': mode, 'start': list(args.start),
                   'goal': list(args.goal), 'fastest_feasible_time': tf,
                   'limits': limits_of(config.robot), 'solve_time_ms': elapsed}, sys.stdout,
                  allow_nan=False)
        sys.stdout.write('\n')
    elif tf is None:
        print(f'no motion time up to 60 s keeps the limits ({mode} mode)')
    else:
        print(f'fastest feasible motion time: {tf:.3f} s ({mode} mode, '
              f'{elapsed / 1e3:.1f} s to find)')
    return 0 if tf is not None else 1


def write_plots(out_dir, result, config):
    """
    Write the figures of the unbalanced and the balanced plan of the task of `result`.

    `result` stands for its own mode if it is one of the two; the other is planned here.
    Messages go to stderr, so stdout keeps only the JSON object or the table.

    Parameters
    ----------
    out_dir : str
        Directory for the PNGs (exists).
    result : PlanResult
        The successful plan of the command line.
    config : PlannerConfig
        Its robot and solver options.

    Returns
    -------
    int
        Exit code: 0 written, 1 a plan failed, 2 the files could not be written.

    """
    plans = {plan_name(result): result}
    for mode, name in (('fixed', 'unbalanced'), ('balanced', 'balanced')):
        if name not in plans:
            plans[name] = plan(result.start, result.goal, result.final_time, mode=mode,
                               robot=config.robot, compare=False,
                               start_velocity=result.start_velocity, **config.options.__dict__)
        if not plans[name].success:
            print(f'cable-balance-plan: error: no figures: the {name} plan failed '
                  f'({plans[name].status}): {plans[name].message}', file=sys.stderr)
            return 1
    try:
        paths = write_figures(plans['unbalanced'], plans['balanced'], out_dir)
    except OSError as error:
        print(f'cable-balance-plan: error: --plot {out_dir}: {error.strerror}', file=sys.stderr)
        return 2
    print(f'cable-balance-plan: wrote {len(paths)} figures to {out_dir}', file=sys.stderr)
    return 0


def main_entry():
    """Console-script entry point (a closed pipe or Ctrl-C ends it quietly)."""
    run(main)


if __name__ == '__main__':
    main_entry()
