"""
Balanced mode finds the best basin of J(mc), not the nearest one.

The audit's tasks (paper robot, default limits): the plan's J was 13 and 1.8 times the
best J that an independent direct method multi-started in the masses found, with lighter
masses; the project's own fixed mode at the better masses reproduces the lower value. The
minimality check's coarse direct solve, multi-started from light to heavy masses, now
ranks the basins and the plan is solved in the best one. Both answer within the default
2 s budget on an idle machine (0.8 s and 1.9 s here under load); the tests give 5 s so
that a busy machine does not turn the first into an honest 'approximate'.
"""

from cable_balance_planner import plan
import numpy as np
import pytest

BUDGET = 5.0

TASKS = {
    'audit-1': ((-0.648, -0.4814, 0.5896), (0.4643, 0.1865, 1.3328), 2.7764, 0.019147,
                (1.220, 4.101, 3.885)),
    'audit-2': ((-0.0258, 0.1654, 0.5547), (-0.1752, 0.2351, 1.3344), 2.1146, 0.095100,
                (3.984, 2.529, 4.479)),
}


@pytest.mark.parametrize('name', TASKS)
def test_the_better_basin_of_the_masses_is_found(name):
    start, goal, tf, J_best, mc_best = TASKS[name]
    result = plan(start, goal, tf, time_budget=BUDGET)
    assert result.success, result.message
    assert abs(result.objective / J_best - 1.0) < 1e-4, result.objective
    np.testing.assert_allclose(result.counterweights, mc_best, atol=2e-2)
    check = result.optimality_check
    assert check['level'] == 'checked' and check['replaced']
    # the fixed mode at the returned masses agrees: a minimum for its own masses
    fixed = plan(start, goal, tf, mode='fixed', counterweights=result.counterweights,
                 compare=False, time_budget=20.0)
    assert fixed.success and fixed.objective >= result.objective * (1.0 - 1e-5)
