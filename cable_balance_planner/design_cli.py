"""
`cable-balance-design`: which counterweights to mount for a workload (no ROS graph needed).

Reads a workload YAML file (tasks and/or seeded random moves, doc/tasks.md), recommends one
set of counterweights for all of its moves (`core.planning.design.design_counterweights`), and
prints a table per task: J unbalanced, J with the recommended masses, J with each move's
own optimal masses (the lower bound), the reduction, the minimum tension and feasibility.
``--json`` prints the same as one JSON object, ``--plot DIR`` writes two figures.
Progress goes to stderr, one line per round of solves.

Exit codes: 0 success, 1 solver failure, 2 bad input.
"""

import argparse
import json
import math
import os
import sys
import time

from .console import run
from .core.planning.config import config_from_params, load_config
from .core.planning.design import check_workers, design_counterweights
from .core.planning.workload import load_workload
from .core.report import _clean, summary

PROG = 'cable-balance-design'
# Figures of --plot, in writing order.
FIGURES = ('design_tasks', 'design_mass_scan')
CASES = (('objective_unbalanced', 'no counterweights', 'tab:red'),
         ('objective', 'recommended counterweights', 'tab:blue'),
         ('objective_per_move_optimal', "each move's own optimum (lower bound)", 'tab:green'))


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message}\n')


def build_parser():
    """Return the argument parser of cable-balance-design."""
    p = _Parser(prog=PROG, description=(
        'Recommend one set of counterweights for a workload of tasks or random moves of a '
        'suspended cable robot, and compare it per task with no counterweights and with '
        "each move's own optimal counterweights."))
    p.add_argument('workload', metavar='WORKLOAD',
                   help='YAML file with tasks: [...] and/or workload: {...} (doc/tasks.md)')
    p.add_argument('--config', metavar='YAML',
                   help="ROS 2 parameters file (default: the paper's robot, Table 1)")
    p.add_argument('--workers', type=int, metavar='N',
                   help='processes solving the moves in parallel (default: one per core; '
                        '1: no pool)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--plot', metavar='DIR',
                   help='write the figures design_tasks.png and design_mass_scan.png into '
                        "DIR (needs the extra 'plot': matplotlib)")
    p.add_argument('--quiet', action='store_true', help='no progress lines on stderr')
    return p


def main(argv=None):
    """Run the design; return the exit code."""
    args = build_parser().parse_args(argv)
    if args.plot is not None:
        try:
            from .plots import require_matplotlib
            require_matplotlib()
            os.makedirs(args.plot, exist_ok=True)
        except (ImportError, OSError) as error:
            reason = error.strerror if isinstance(error, OSError) else error
            print(f'{PROG}: error: --plot {args.plot}: {reason}', file=sys.stderr)
            return 2
    try:
        if args.workers is not None:
            try:
                check_workers(args.workers)
            except ValueError as error:
                raise ValueError(f'--{error}') from None
        config = load_config(args.config) if args.config else config_from_params({})
        tasks, random_moves = load_workload(args.workload)
        started = time.perf_counter()

        def progress(stage, count, total):
            if not args.quiet:
                print(f'{PROG}: {stage}: {count} solves ({total} in total, '
                      f'{time.perf_counter() - started:.1f} s)', file=sys.stderr, flush=True)

        design = design_counterweights(tasks, random_moves, robot=config.robot,
                                       workers=args.workers, progress=progress,
                                       scan=args.plot is not None, **config.options.__dict__)
    except ValueError as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    if args.json:
        json.dump(design_json(design), sys.stdout, allow_nan=False)
        sys.stdout.write('\n')
    else:
        print(format_design(design))
    if not design.success:
        print(f'{PROG}: error: the design failed ({design.status}): {design.message}',
              file=sys.stderr)
        return 1
    if args.plot is not None:
        try:
            paths = write_design_figures(design, args.plot)
        except OSError as error:
            print(f'{PROG}: error: --plot {args.plot}: {error.strerror}', file=sys.stderr)
            return 2
        print(f'{PROG}: wrote {len(paths)} figures to {args.plot}', file=sys.stderr)
    return 0


def design_json(design):
    """Return the JSON object of a design: totals, counterweights, one entry per task."""
    tasks = []
    for report in design.tasks:
        moves = []
        for move, own in zip(report.moves, report.per_move_optimal):
            item = summary(move)
            item['mode'] = 'balanced'
            item['objective_per_move_optimal'] = own.objective if own.success else None
            item['counterweights_per_move_optimal'] = own.counterweights if own.success \
                else None
            moves.append(item)
        tasks.append({
            'name': report.spec.name, 'cycle': report.spec.cycle,
            'waypoints': [list(map(float, p)) for p in report.spec.waypoints],
            'times': [float(t) for t in report.spec.times],
            'objective': report.objective,
            'objective_unbalanced': report.objective_unbalanced,
            'objective_per_move_optimal': report.objective_per_move_optimal,
            'reduction_percent': report.reduction_percent,
            'above_optimum_percent': report.above_optimum_percent,
            'min_tension': report.min_tension, 'feasible': report.feasible,
            'moves': moves})
    return _clean({
        'status': design.status, 'message': design.message,
        'counterweights': design.counterweights if design.success else None,
        'objective': design.objective, 'objective_unbalanced': design.objective_unbalanced,
        'objective_per_move_optimal': design.objective_per_move_optimal,
        'reduction_percent': design.reduction_percent,
        'active_bounds': design.active_bounds, 'kkt_residual': design.kkt_residual,
        'feasible': all(t.feasible for t in design.tasks),
        'tasks': tasks, 'moves': design.moves, 'iterations': design.iterations,
        'solves': design.solves, 'workers': design.workers,
        'solve_time_ms': design.solve_time_ms,
        'scan': None if design.scan is None else {
            'offsets': design.scan['offsets'], 'objective': design.scan['objective']}})


def _num(value, spec='.4f'):
    return 'n/a' if value is None or not math.isfinite(value) else format(value, spec)


def format_design(design):
    """Format the design as a table: one row per task, then the totals."""
    masses = '  '.join(f'mc{i + 1} = {m:.4f}' for i, m in enumerate(design.counterweights))
    lines = [f'counterweight design for {len(design.tasks)} tasks, {design.moves} moves: '
             f'{design.status}',
             f'  recommended counterweights  {masses} kg'
             f' (at a bound: {design.active_bounds or "none"})']
    if not design.success:
        lines.append(f'  {design.message}')
    width = max([len('task'), len('total')] + [len(t.spec.name) for t in design.tasks])
    header = (f'  {"task":<{width}}  moves  J unbalanced  J recommended  J own optima  '
              f'reduction %  above optima %  min tension N  feasible')
    lines += ['', header, '  ' + '-' * (len(header) - 2)]

    def row(name, moves, J0, J, Jopt, reduction, above, T_min, feasible):
        return (f'  {name:<{width}}  {moves:5d}  {_num(J0):>12}  {_num(J):>13}  '
                f'{_num(Jopt):>12}  {_num(reduction, ".1f"):>11}  {_num(above, ".1f"):>14}  '
                f'{_num(T_min, ".2f"):>13}  {"yes" if feasible else "NO":>8}')

    for t in design.tasks:
        lines.append(row(t.spec.name, len(t.moves), t.objective_unbalanced, t.objective,
                         t.objective_per_move_optimal, t.reduction_percent,
                         t.above_optimum_percent, t.min_tension, t.feasible))
    J, Jopt = design.objective, design.objective_per_move_optimal
    above = 100.0 * (J / Jopt - 1.0) if Jopt and math.isfinite(J) else math.nan
    T_min = min((t.min_tension for t in design.tasks if t.min_tension is not None),
                default=None)
    lines += ['  ' + '-' * (len(header) - 2),
              row('total', design.moves, design.objective_unbalanced, J, Jopt,
                  design.reduction_percent, above, T_min, all(t.feasible for t in design.tasks)),
              '', f'  J in (N m)^2 s (eq. 32, summed over the moves); {design.solves} '
              f'single-move solves, {design.iterations} Newton steps, '
              f'{design.solve_time_ms / 1e3:.2f} s']
    return '\n'.join(lines)


def _figure(width, height):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=100, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def plot_tasks(design):
    """Bar chart: per task, J unbalanced, with the recommended masses and the lower bound."""
    import numpy as np
    names = [t.spec.name for t in design.tasks]
    fig = _figure(max(6.0, 0.45 * len(names) + 2.0) + 2.5, 4.2)
    ax = fig.subplots()
    x = np.arange(len(names))
    for j, (key, label, color) in enumerate(CASES):
        values = [getattr(t, key) for t in design.tasks]
        values = [np.nan if v is None else v for v in values]
        ax.bar(x + (j - 1) * 0.27, values, 0.27, label=label, color=color, gid=key)
    ax.set_xticks(x, names, rotation=60 if len(names) > 6 else 0, ha='right'
                  if len(names) > 6 else 'center')
    ax.set_yscale('log')
    ax.set_ylabel(r'J = $\int \tau^T \tau$ dt  ((N m)$^2$ s)')
    masses = ', '.join(f'{m:.3f}' for m in design.counterweights)
    ax.set_title(f'J per task\nrecommended counterweights [{masses}] kg')
    ax.grid(True, axis='y', alpha=0.3)
    # outside the axes, right of them: over the bars it would hide some of them
    ax.legend(fontsize='small', loc='upper left', bbox_to_anchor=(1.01, 1.0))
    return fig


def plot_mass_scan(design):
    """Total J along each mass axis around the recommended masses (one panel per cable)."""
    offsets, J = design.scan['offsets'], design.scan['objective']
    n = len(design.counterweights)
    fig = _figure(3.6 * n, 3.4)
    axes = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    for i, ax in enumerate(axes):
        mc = design.counterweights[i] + offsets
        ax.plot(mc, J[i], 'o-', color='tab:blue', gid=f'scan_{i + 1}')
        ax.axvline(design.counterweights[i], color='k', linestyle=':', linewidth=1)
        ax.plot([design.counterweights[i]], [design.objective], 'k*', markersize=10)
        ax.set_xlabel(f'mc{i + 1} (kg)')
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(r'total J ((N m)$^2$ s)')
    fig.suptitle('total J of the workload along each counterweight axis, the other masses '
                 'at the recommended values (*)')
    return fig


def write_design_figures(design, out_dir):
    """Write `FIGURES` as PNGs into out_dir; return their paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, maker in zip(FIGURES, (plot_tasks, plot_mass_scan)):
        path = os.path.join(out_dir, f'{name}.png')
        maker(design).savefig(path, dpi=100)
        paths.append(path)
    return paths


def main_entry():
    """Console-script entry point (a closed pipe or Ctrl-C ends it quietly)."""
    run(main)


if __name__ == '__main__':
    main_entry()
