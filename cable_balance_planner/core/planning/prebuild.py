"""
Build the compiled libraries of common robot sizes ahead of the first plan.

::

    python -m cable_balance_planner.core.planning.prebuild [--cables 3 4 6]

For each number of cables n, builds into the compile cache (`core.model.codegen`) every
library a plan with the default limits uses (`problem.load_models`: the model, the
canonical system, the limits and the exact law), as the node's warm-up and the first plan
of that size would; a library already in the cache is only loaded. The libraries depend
on n alone (a robot's numbers are inputs), so one build serves every robot of that size.
Run it after installing (or in a CI step before the tests), so that no first plan, test
timeout or node start-up pays for the compile. Exit code 0 when every library compiled,
1 when one fell back to the slower interpreted path (the log says why).
"""

import argparse
import logging
import math
import sys
import time

from .problem import load_models
from ..model import codegen
from ..model.robot import RobotParameters

# Robot sizes built by default: the paper's three cables and the common four and six.
DEFAULT_CABLES = (3, 4, 6)


def regular_robot(n, radius=1.2, height=1.5):
    """Return a robot of n >= 3 anchors on a regular polygon (any robot of n serves)."""
    angles = [2.0 * math.pi * (k / n + 0.25) for k in range(n)]
    anchors = tuple((radius * math.cos(a), radius * math.sin(a), height) for a in angles)
    return RobotParameters(anchors=anchors)


def prebuild(cables=DEFAULT_CABLES, log=print):
    """
    Build (or load) the libraries of each robot size of `cables`; return if all compiled.

    Parameters
    ----------
    cables : iterable of int
        Numbers of cables.
    log : callable
        Receives one line per robot size.

    Returns
    -------
    bool
        False if compilation is disabled or failed for a library (planning then works,
        slower).

    """
    ok = codegen.jit_enabled() and codegen.c_compiler() is not None
    for n in cables:
        t0 = time.perf_counter()
        system, _ = load_models(regular_robot(n) if n != 3 else RobotParameters())
        compiled = system._fns['f_jac'].function.class_name() == 'External'
        ok = ok and compiled
        log(f'{n} cables: {"compiled libraries" if compiled else "NOT compiled (interpreted)"}'
            f' ready after {time.perf_counter() - t0:.1f} s, cache {codegen.cache_dir()}')
    return ok


def main(argv=None):
    """Command-line entry; return the exit code."""
    parser = argparse.ArgumentParser(prog='python -m cable_balance_planner.core.planning.'
                                     'prebuild', description=__doc__.splitlines()[1])
    parser.add_argument('--cables', type=int, nargs='+', default=list(DEFAULT_CABLES),
                        metavar='N', help='numbers of cables (default 3 4 6)')
    args = parser.parse_args(argv)
    if any(n < 3 for n in args.cables):
        parser.error('--cables: a robot has at least 3 cables')
    logging.basicConfig(level=logging.INFO, format='%(message)s')
    return 0 if prebuild(args.cables) else 1


if __name__ == '__main__':
    sys.exit(main())
