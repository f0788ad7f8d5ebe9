"""
`cable-balance-plan`: offline planning from the command line, no ROS graph needed.

Exit codes: 0 success, 1 solver failure (status not 'success'), 2 bad input.
"""

import argparse
import json
import sys

from .core.config import config_from_params, load_config
from .core.planner import plan
from .core.report import format_table, to_json_dict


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
    p.add_argument('--final-time', type=float, required=True, metavar='TF',
                   help='motion time tf, s')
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
    return p


def main(argv=None):
    """Run the offline planner; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        config = load_config(args.config) if args.config else config_from_params({})
        mode = args.mode or config.params['mode']
        counterweights = args.counterweights
        if counterweights is None and mode == 'fixed' and config.params['counterweights']:
            counterweights = config.params['counterweights']
        if args.samples < 2:
            raise ValueError(f'--samples must be >= 2, got {args.samples}')
        result = plan(args.start, args.goal, args.final_time, mode=mode,
                      counterweights=counterweights, robot=config.robot,
                      compare=not args.no_compare, **config.options.__dict__)
    except ValueError as error:
        print(f'cable-balance-plan: error: {error}', file=sys.stderr)
        return 2
    if args.json:
        json.dump(to_json_dict(result, args.samples), sys.stdout, allow_nan=False)
        sys.stdout.write('\n')
    else:
        print(format_table(result))
    return 0 if result.success else 1


def main_entry():
    """Console-script entry point."""
    sys.exit(main())


if __name__ == '__main__':
    main_entry()
