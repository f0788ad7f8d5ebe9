#!/usr/bin/env python3
"""
Solve the paper's two paths and compare with its Tables 3, 4, 6 and 7.

Plans each path unbalanced (fixed mode, zero counterweights) and balanced, writes the Path 1
figures (``cable_balance_planner.plots.write_figures``) into ``doc/figures/`` and prints a
Markdown table: paper value, this planner's value, difference. Run from anywhere:

    python3 scripts/paper_comparison.py [--out-dir DIR] [--no-figures]

The package is imported from this checkout, installed or not; figures need matplotlib
(``pip install '.[plot]'``).
"""

import argparse
from pathlib import Path
import sys

REPO = Path(__file__).resolve().parents[1]

# The paper's tasks (Tables 2 and 5) and results (Tables 3, 4, 6, 7).
PATHS = {
    1: {'start': (0.5, -0.3, 1.1), 'goal': (-0.1, 0.45, 0.3), 'final_time': 1.0,
        'tables': (3, 4), 'J_unbalanced': 0.6186, 'J_balanced': 0.1600,
        'mc': (0.9420, 0.0908, 2.0961)},
    2: {'start': (-0.4, -0.2, 0.55), 'goal': (0.35, 0.05, 1.2), 'final_time': 1.0,
        'tables': (6, 7), 'J_unbalanced': 1.5445, 'J_balanced': 0.1691,
        'mc': (1.7632, 2.8214, 2.4851)},
}
J_UNIT = '(N m)^2 s'


def solve(path, plan):
    """
    Plan one paper path in both modes.

    Parameters
    ----------
    path : dict
        An entry of `PATHS`.
    plan : callable
        ``cable_balance_planner.plan``.

    Returns
    -------
    tuple of PlanResult
        (unbalanced, balanced).

    """
    task = (path['start'], path['goal'], path['final_time'])
    from cable_balance_planner import paper_robot

    # the paper's problem: no tension, torque or floor limit
    PAPER_PROBLEM = paper_robot().without_limits()  # noqa: N806
    unbalanced = plan(*task, mode='fixed', compare=False, robot=PAPER_PROBLEM)
    balanced = plan(*task, mode='balanced', compare=False, robot=PAPER_PROBLEM)
    for result in (unbalanced, balanced):
        if not result.success:
            raise RuntimeError(f'{result.mode} plan of {task} failed ({result.status}): '
                               f'{result.message}')
    return unbalanced, balanced


def comparison_rows(number, path, unbalanced, balanced):
    """
    Return the table rows of one path: (path, table, quantity, paper, planner).

    Parameters
    ----------
    number : int
        Path number, 1 or 2.
    path : dict
        Its entry of `PATHS`.
    unbalanced, balanced : PlanResult
        Its plans.

    Returns
    -------
    list of tuple

    """
    t_J, t_mc = path['tables']
    rows = [(number, t_J, f'J unbalanced, {J_UNIT}', path['J_unbalanced'], unbalanced.objective),
            (number, t_J, f'J balanced, {J_UNIT}', path['J_balanced'], balanced.objective),
            (number, t_J, 'reduction of J, %',
             100.0 * (1.0 - path['J_balanced'] / path['J_unbalanced']),
             100.0 * (1.0 - balanced.objective / unbalanced.objective))]
    for i, (paper, planner) in enumerate(zip(path['mc'], balanced.counterweights)):
        rows.append((number, t_mc, f'mc{i + 1}, kg', paper, float(planner)))
    return rows


def markdown_table(rows):
    """
    Format comparison rows as a Markdown table with the difference planner - paper.

    Values have the paper's 4 decimals (2 for percentages); differences 2 significant
    digits, with the relative difference.
    """
    lines = ['| Path | Paper table | Quantity | Paper | This planner | Difference |',
             '|:---:|:---:|---|---:|---:|---:|']
    for number, table, quantity, paper, planner in rows:
        d = planner - paper
        percent = quantity.endswith('%')
        decimals = 2 if percent else 4
        relative = '' if percent else f' ({100.0 * d / paper:+.2g} %)'
        lines.append(f'| {number} | {table} | {quantity} | {paper:.{decimals}f} | '
                     f'{planner:.{decimals}f} | {d:+.2g}{relative} |')
    return '\n'.join(lines)


def main(argv=None):
    """Solve both paths, write the Path 1 figures, print the table; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out-dir', default=str(REPO / 'doc' / 'figures'),
                        help='directory of the Path 1 figures (default: doc/figures)')
    parser.add_argument('--no-figures', action='store_true', help='print the table only')
    args = parser.parse_args(argv)
    # This checkout's package, whether or not (or whichever version) it is installed.
    sys.path.insert(0, str(REPO))
    from cable_balance_planner import plan
    from cable_balance_planner.plots import write_figures

    rows = []
    for number, path in PATHS.items():
        unbalanced, balanced = solve(path, plan)
        rows += comparison_rows(number, path, unbalanced, balanced)
        if number == 1 and not args.no_figures:
            written = write_figures(unbalanced, balanced, args.out_dir)
            print(f'wrote {", ".join(written)}', file=sys.stderr)
    print(markdown_table(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
