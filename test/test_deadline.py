"""
Deadlines that end early: what the worker's low-priority job relies on.

Inside `deadline.stop_when(condition)` every solver's deadline has expired once the
condition holds: a plan, the indirect method and the coarse direct solve end with their
time-budget status at once, and outside the block they solve as before.
"""

from cable_balance_planner import plan
from cable_balance_planner.core.deadline import expired, stop_when
from cable_balance_planner.core.direct.direct import solve_coarse
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.planning.problem import Budget
import numpy as np

START, GOAL, TF = (-0.2, -0.1, 0.6), (0.3, 0.2, 1.2), 1.0


def test_a_plan_stopped_early_ends_with_the_time_budget_and_then_plans_again():
    budget = Budget.of(60.0)
    with stop_when(lambda: True):
        assert budget.spent() and budget.left() == 0.0 and expired(budget.deadline)
        stopped = plan(START, GOAL, TF, compare=False, time_budget=60.0)
    assert stopped.status == 'time_budget' and not stopped.success
    assert not budget.spent() and budget.left() > 59.0
    again = plan(START, GOAL, TF, compare=False, time_budget=60.0)
    assert again.success, again.message


def test_the_condition_is_asked_during_a_solve():
    """A condition that turns true mid-solve ends the coarse direct solve there."""
    robot = paper_robot()
    asked = []

    def after_a_few():
        asked.append(1)
        return len(asked) > 3
    full = solve_coarse(robot, np.array(START), np.array(GOAL), 6.0, intervals=30,
                        time_limit=60.0)
    assert full.success
    with stop_when(after_a_few):
        cut = solve_coarse(robot, np.array(START), np.array(GOAL), 6.0, intervals=30,
                           time_limit=60.0)
    assert not cut.success and len(asked) > 3
