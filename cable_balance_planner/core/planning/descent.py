"""
The masses of one move descended by fixed-mode solves: `stages.descend_masses`'s solver.

The bounded Newton method of the task planner (`balancing.minimise_total`) evaluates
J(mc) and dJ/dmc = -mu(tf) by fixed-mode solves. For one move, each of them starts from
the plan at the masses before (`WarmMoveSolver`): a solve of 0.05-0.3 s that follows one
extremal as the masses change, where `pipeline.plan` from scratch takes 0.5-2.5 s on a
slow move. A warm solve that fails, or takes more than `SLOW_FACTOR` times the last one
that converged (at least `MIN_SOLVE_TIME`), counts as J = inf: the Newton method then
halves its step (a long step lands where the extremal of the last plan has no
continuation, and a solve from scratch there finds another one, or none in the time).
"""

import math
import time

import numpy as np

from .moves import Move, MoveSolver, totals
from .problem import Budget
from .stages import resolve_fixed

# A warm solve may take this many times the last converged one, and at least this long, s.
SLOW_FACTOR = 4.0
MIN_SOLVE_TIME = 0.5


class WarmMoveSolver(MoveSolver):
    """
    A `MoveSolver` of one move whose fixed-mode solves start from the last plan.

    Parameters
    ----------
    problem : Problem
        The balanced problem of the move.
    budget : Budget
        The plan's budget: every solve stops at its deadline.
    start : PlanResult
        A fixed-mode plan of the move (the first warm start).

    """

    def __init__(self, problem, budget, start):
        """Keep the problem and the first warm start; see the class docstring."""
        move = Move(tuple(problem.start), tuple(problem.goal), problem.final_time)
        super().__init__(problem.robot, [move], problem.options,
                         budget=max(budget.left(), 0.0))
        self.problem, self.plan_budget, self.last = problem, budget, start
        self.solve_time = MIN_SOLVE_TIME / SLOW_FACTOR

    def at_masses(self, mc_list, stage=''):
        """Solve the move at each set of masses, warm; see `MoveSolver.at_masses`."""
        out = []
        for mc in mc_list:
            mc = np.asarray(mc, dtype=float)
            t0 = time.perf_counter()
            cap = max(SLOW_FACTOR * self.solve_time, MIN_SOLVE_TIME)
            budget = Budget(min(self.plan_budget.deadline, t0 + cap))
            result = (None if budget.spent()
                      else resolve_fixed(self.last, self.problem, budget, mc))
            self.solves += 1
            if result is None:
                n = self.robot.n_cables
                out.append((math.inf, np.full(n, np.nan), [self.last]))
                continue
            self.last, self.solve_time = result, time.perf_counter() - t0
            out.append((*totals([result]), [result]))
        return out


def descend(problem, budget, start):
    """Run `minimise_total` from the fixed-mode plan `start`; return its Optimum."""
    from .balancing import minimise_total
    solver = WarmMoveSolver(problem, budget, start)
    return minimise_total(solver, start.counterweights,
                          mc_max=problem.robot.counterweight_max,
                          evaluated=(start.objective, np.asarray(start.dJ_dmc), [start]))
