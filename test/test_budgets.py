"""
Issue 23 in the core: overflow, parameter ranges, task budgets, time-dependent replans.

An overflow is a failed plan, a task's budget covers the task, and --replan tells
time-dependent outcomes apart. Fast: small budgets, no ROS graph.
"""

import io
import re
import time

from cable_balance_planner.core.indirect.bvp import SolverOptions
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.planning import config as config_module
from cable_balance_planner.core.planning import pipeline, ranges
from cable_balance_planner.core.planning.config import config_from_params
from cable_balance_planner.core.planning.moves import Move, MoveSolver
from cable_balance_planner.core.planning.pipeline import plan
from cable_balance_planner.core.planning.task import plan_task
from cable_balance_planner.ros import replan as replan_module
from cable_balance_planner.ros.replan import Recorded, replan, Request
import pytest

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0


def test_an_overflow_inside_a_solve_is_a_failed_plan(monkeypatch):
    """robot.mass: 1e300 raised OverflowError out of the node's worker and the CLI."""
    def overflow(*args, **kwargs):
        raise OverflowError(34, 'Numerical result out of range')

    monkeypatch.setattr(pipeline, 'solve_plan', overflow)
    result = plan(START, GOAL, TF, compare=False)
    assert not result.success and result.status == 'numerical_error'
    assert result.message == ('numerical failure in the solve: OverflowError: (34, '
                              "'Numerical result out of range')")
    assert result.counterweights is None


@pytest.mark.parametrize('final_time, match', [
    (1e300, 'final_time must be at most 3600 s, got 1e+300'),
    (3600.5, 'final_time must be at most 3600 s'),
])
def test_a_final_time_beyond_an_hour_is_refused(final_time, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        plan(START, GOAL, final_time)


def test_every_numeric_parameter_has_a_range_that_names_it():
    numeric = [name for name, (default, _) in config_module.ALL_PARAMETERS.items()
               if isinstance(default, (int, float)) and not isinstance(default, bool)]
    assert set(numeric) <= set(ranges.RANGES)
    for name in numeric:
        default = config_module.ALL_PARAMETERS[name][0]
        low, high, unit, _ = ranges.RANGES[name]
        value = type(default)(high * 10 + 1)
        expected = f'config parameters: {name} must be from {low:g} to {high:g}' + (
            f' {unit}' if unit else '')
        with pytest.raises(ValueError, match=f'^{re.escape(expected)}'):
            config_module.config_from_params_checked({name: value})


def test_a_task_budget_covers_the_whole_task():
    """A 5000-point task got no status in 300 s: its budget did not cover the task."""
    waypoints = [START, GOAL, (0.2, -0.1, 0.6), START]
    t0 = time.perf_counter()
    result = plan_task(waypoints, [1.0, 1.0, 1.0], mode='fixed', compare=False,
                       task_budget=0.001)
    assert time.perf_counter() - t0 < 30.0      # generous: no solve was started
    assert not result.success and result.status == 'time_budget'
    assert 'the time budget of the whole task (0.001 s) ran out' in result.message


def test_a_job_never_gets_more_budget_than_the_task_has_left():
    solver = MoveSolver(paper_robot(), [Move(START, GOAL, TF)], SolverOptions(time_budget=30.0),
                        budget=60.0)
    seen = []

    class Spy:
        def submit(self, fn, robot, move, mode, mc, options):
            seen.append(options['time_budget'])
            return solver_executor.submit(fn, robot, move, mode, mc, options)

    solver_executor, solver.executor = solver.executor, Spy()
    solver.deadline = time.perf_counter() + 5.0
    solver.run([(0, 'fixed', None)])
    assert 0.0 < seen[0] <= 5.0


# --replan: outcomes that depend on time are not differences ------------------------------

def _request(status, ok=False, objective=None, counterweights=None):
    rec = Recorded(ok=ok, message='plan failed' if not ok else 'planned', mode='fixed',
                   objective=objective, counterweights=counterweights,
                   values={'status': status, 'mode': 'fixed'})
    return Request('/cable_balance_planner/plan_request', list(GOAL), list(START), TF,
                   recorded=rec, request_id=1, configs=[config_from_params({})])


def test_replan_reports_a_recorded_time_budget_as_not_comparable():
    """On an unmodified bag: '13 ok, 1 differ' (a request recorded as time_budget solves)."""
    out = io.StringIO()
    assert replan([_request('time_budget')], list(START), 1e-3, 1e-3, out) == 0
    text = out.getvalue()
    assert 'not comparable: recorded time_budget (depends on the load; now success' in text
    assert text.splitlines()[-1] == ('1 requests: 0 ok, 0 differ, 1 not comparable '
                                     '(time-dependent outcomes)')


def test_replan_solves_a_new_time_budget_again_with_a_larger_budget(monkeypatch):
    """On a loaded machine two requests recorded OK failed on time_budget: not a change."""
    reference = plan(START, GOAL, TF, mode='fixed', compare=False)
    budgets, real_plan = [], plan

    def slow_plan(*args, time_budget, **kwargs):
        budgets.append(time_budget)
        result = real_plan(*args, time_budget=time_budget, **kwargs)
        if time_budget < 10.0:              # as a loaded machine: out of time
            result.success, result.status = False, 'time_budget'
        return result

    monkeypatch.setattr(pipeline, 'plan', slow_plan)
    request = _request('success', ok=True, objective=reference.objective,
                       counterweights=[0.0, 0.0, 0.0])
    out = io.StringIO()
    assert replan([request], list(START), 1e-3, 1e-3, out) == 0
    assert budgets == [2.0, 2.0 * replan_module.REPLAN_BUDGET_FACTOR]
    assert out.getvalue().splitlines()[-1] == '1 requests: 1 ok, 0 differ'
