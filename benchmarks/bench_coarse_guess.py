"""
The coarse direct solution as the guess of the indirect solver, on issue 9's hard tasks.

Run from the repository root::

    .venv/bin/python benchmarks/bench_coarse_guess.py

For each task (limits off: the indirect solver is the paper's unconstrained one) it prints
what `plan` does today, what `solve_coarse` (balanced: `solve_coarse_multistart`) finds,
and what one `bvp.active_set` solve started from the coarse states, co-states, mu and
masses (`CoarseSolution.state`) gives: status, J, the solve time and the largest z of the
motion (the paper's equations let a motion pass above the anchors, which `solve_coarse`
does not allow). No ROS.
"""

import math
import time

from cable_balance_planner import plan, RobotParameters, SolverOptions
from cable_balance_planner.core.direct.direct import solve_coarse, solve_coarse_multistart
from cable_balance_planner.core.indirect.bvp import active_set
from cable_balance_planner.core.indirect.pmp import CanonicalSystem
from cable_balance_planner.core.model.ends import Ends
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.result import objective
import numpy as np


def cases():
    """Return (name, robot, start, goal, tf, fixed masses or None)."""
    hexagon = RobotParameters(anchors=tuple(
        (1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
        for k in range(6))).without_limits()
    square = RobotParameters(anchors=((1, 1, 1.6), (-1, 1, 1.6), (-1, -1, 1.6),
                                      (1, -1, 1.6))).without_limits()
    paper = paper_robot().without_limits()
    path1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3))
    return [('near the top, fixed', paper, (-0.2639, 0.0118, 1.3987),
             (-0.0585, -0.0103, 1.3135), 2.2237, np.zeros(3)),
            ('Path 1 balanced 10 s', paper, *path1, 10.0, None),
            ('Path 1 fixed 20 s', paper, *path1, 20.0, np.zeros(3)),
            ('six cables balanced', hexagon, (-0.346, -0.6619, 1.1017),
             (0.6828, 0.5688, 1.3179), 1.1272, None),
            ('four cables fixed 15 s', square, *path1, 15.0, np.zeros(4))]


def main():
    """Run the comparison and print one line per task."""
    options = SolverOptions()
    for name, robot, start, goal, tf, mc in cases():
        mode = 'balanced' if mc is None else 'fixed'
        t0 = time.perf_counter()
        today = plan(start, goal, tf, mode=mode, counterweights=mc, robot=robot,
                     compare=False)
        t1 = time.perf_counter()
        if mc is None:
            coarse = solve_coarse_multistart(robot, start, goal, tf)
        else:
            coarse = solve_coarse(robot, start, goal, tf, mc_fixed=mc)
        t2 = time.perf_counter()
        system = CanonicalSystem(robot)
        free = np.zeros(robot.n_cables, bool) if mc is not None else coarse.mc > 0.0
        exact = active_set(system, Ends(np.array(start), np.array(goal)), coarse.t,
                           coarse.state(), coarse.mc, free, options, time.perf_counter() + 5.0,
                           balanced=mc is None)
        t3 = time.perf_counter()
        if exact.status == 'success':
            J = objective(system, exact.sol.sol, exact.mc, exact.sol.x)
            z_top = float(np.max(exact.sol.y[2]))
        else:
            J = z_top = math.nan
        print(f'{name:24s} plan: {today.status} J={today.objective:.5g} '
              f'{1e3 * (t1 - t0):.0f} ms | coarse: {coarse.status} J={coarse.objective:.5g} '
              f'{1e3 * (t2 - t1):.0f} ms | BVP from it: {exact.status} J={J:.5g} '
              f'{1e3 * (t3 - t2):.0f} ms, z max {z_top:.3f} m')


if __name__ == '__main__':
    main()
