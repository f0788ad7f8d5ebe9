"""
Balanced mode finds the best basin of J(mc), not the nearest one.

The audit's tasks (paper robot, default limits): the plan's J was 13 and 1.8 times the
best J that an independent direct method multi-started in the masses found, with lighter
masses; the project's own fixed mode at the better masses reproduces the lower value. A
fast move near the anchor plane of the robustness benchmark had 2.4 times the best J, at
heavier masses. The minimality check's coarse direct solve, multi-started from light to
heavy masses, now ranks the basins and the plan is solved in the best one. All answer
within the default 2 s budget on an idle machine (0.8 s, 1.9 s under load, and 1.1 s);
the tests give 5 s so that a busy machine does not turn one into an honest 'approximate'.
"""

from cable_balance_planner import plan
from cable_balance_planner.core.planning import pipeline, stages
from cable_balance_planner.core.planning.problem import (Budget, build_problem, check_request,
                                                         make_options)
import numpy as np
import pytest

BUDGET = 5.0

TASKS = {
    'audit-1': ((-0.648, -0.4814, 0.5896), (0.4643, 0.1865, 1.3328), 2.7764, 0.019147,
                (1.220, 4.101, 3.885)),
    'audit-2': ((-0.0258, 0.1654, 0.5547), (-0.1752, 0.2351, 1.3344), 2.1146, 0.095100,
                (3.984, 2.529, 4.479)),
    # a fast move answered from the coarse direct solve (seeded robustness task 15, paper
    # set, seed 7): the coarse solve's basin was J 0.0486 at (6.86, 4.90, 4.96) kg
    'coarse-15': ((0.1585, -0.063, 1.331), (-0.5034, -0.1429, 1.3099), 1.5733, 0.0205465,
                  (4.016, 2.234, 2.801)),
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


def test_an_unfinished_better_basin_still_gives_its_verified_plan(monkeypatch):
    """
    Where the plan of a better basin does not finish, its verified plan is the answer.

    The globalisation from the better coarse basin is cut after the fixed-mode plan at its
    coarse masses (the stages that release the masses never finish, as on slow moves in
    2 s); that plan is optimal for its masses and far below the poor basin's, so it is the
    anytime answer: 'approximate', its masses near the better basin's.
    """
    start, goal, tf, J_best, mc_best = TASKS['audit-1']
    poor = plan(start, goal, tf, mode='fixed', counterweights=(0.546, 2.650, 2.449),
                compare=False, time_budget=BUDGET)
    assert poor.success and poor.objective > 0.2, poor.message
    poor.mode = 'balanced'
    robot = poor.robot
    ends, tf, _ = check_request(robot, start, goal, tf, 'balanced', None, None)
    problem = build_problem(robot, ends, tf, 'balanced', None, make_options({}))
    monkeypatch.setattr(stages, 'GLOBALISATION',
                        (stages.coarse_direct, stages.fixed_at_coarse_masses))
    answer = pipeline.check_optimality(poor, problem, Budget.of(BUDGET))
    monkeypatch.undo()
    assert answer.status == 'approximate' and answer.has_plan, answer.message
    assert 'fixed-mode optimum at masses' in answer.message
    assert answer.optimality_check['replaced']
    assert answer.objective < 0.5 * poor.objective
    np.testing.assert_allclose(answer.counterweights, mc_best, atol=0.3)
    # optimal for its own masses: the fixed mode there agrees
    fixed = plan(start, goal, tf, mode='fixed', counterweights=answer.counterweights,
                 compare=False, time_budget=20.0)
    assert fixed.success and abs(fixed.objective / answer.objective - 1.0) < 1e-5
