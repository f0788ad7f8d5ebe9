"""
Balanced mode's anytime answer: a verified plan with a certified gap, never nothing.

J >= 0 for every set of counterweights, so a balanced plan with effort J is within
J / J_unb (of the unbalanced effort J_unb) of the best balancing that exists. A balanced
plan whose masses are not proven best is 'approximate' (no success, the plan kept) unless
that gap is at most ``balance_tolerance``; the stages that decide are forced here
(a spent budget, a pipeline cut short), so the tests do not depend on the machine's speed.
"""

import json
import os
import subprocess
import sys

from cable_balance_planner import plan
from cable_balance_planner.core.model.ends import Ends
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.planning import pipeline, stages
from cable_balance_planner.core.planning.problem import Budget, build_problem, make_options
from cable_balance_planner.core.report import to_json_dict
from cable_balance_planner.ros import messages
import numpy as np
import pytest

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3))
BUDGET = 30.0


def cut_short(monkeypatch):
    """Let balanced mode's pipeline end after the fixed-mode solve at the coarse masses."""
    full = pipeline.extremal_stages
    monkeypatch.setattr(pipeline, 'extremal_stages', lambda problem: (
        (stages.coarse_direct, stages.fixed_at_coarse_masses) if problem.balanced
        else full(problem)))


def test_a_pipeline_cut_short_answers_with_the_verified_plan(monkeypatch):
    cut_short(monkeypatch)
    result = plan(*PATH1, 3.0, compare=False, time_budget=BUDGET, balance_tolerance=0.0)
    assert result.status == 'approximate' and not result.success, result.message
    assert result.has_plan and result.mode == 'balanced' and result.limits_feasible
    assert 'not proven the best' in result.message and 'certified gap' in result.message
    # the certificate: J over the unbalanced optimum of the same task, both solved here
    unbalanced = plan(*PATH1, 3.0, mode='fixed', compare=False, time_budget=BUDGET)
    assert unbalanced.success
    assert result.objective_unbalanced == pytest.approx(unbalanced.objective, rel=1e-6)
    assert result.balance_gap == pytest.approx(result.objective / unbalanced.objective,
                                               rel=1e-6)
    assert result.balance_gap > 0.0
    # it is the fixed-mode optimum at its masses: the same masses in fixed mode agree
    fixed = plan(*PATH1, 3.0, mode='fixed', counterweights=result.counterweights,
                 compare=False, time_budget=BUDGET)
    assert fixed.success and fixed.objective == pytest.approx(result.objective, rel=1e-5)
    # the JSON of the CLI carries the plan, its gap and no success
    out = to_json_dict(result, samples=5)
    assert out['status'] == 'approximate' and out['balance_gap'] == result.balance_gap
    assert len(out['trajectory']['t']) == 5 and out['counterweights'] is not None
    # the node's status keys
    values = messages.result_values(result)
    assert values['balance_gap'] == result.balance_gap


def test_a_small_certified_gap_is_a_success(monkeypatch):
    """The same plan with a tolerance above its gap: success, the reason in the message."""
    cut_short(monkeypatch)
    first = plan(*PATH1, 3.0, compare=False, time_budget=BUDGET, balance_tolerance=0.0)
    assert first.status == 'approximate'
    tolerance = 2.0 * first.balance_gap
    if tolerance > 1.0:
        pytest.skip('this plan is not balanced enough for a meaningful tolerance')
    result = plan(*PATH1, 3.0, compare=False, time_budget=BUDGET,
                  balance_tolerance=tolerance)
    assert result.success and result.status == 'success'
    assert 'certified gap' in result.message
    assert result.balance_gap == pytest.approx(first.balance_gap, rel=1e-6)


def test_a_minimality_check_that_did_not_finish_is_no_success():
    robot = paper_robot()
    problem = build_problem(robot, Ends(np.array(PATH1[0]), np.array(PATH1[1])), 3.0,
                            'balanced', None, make_options({'time_budget': BUDGET}))
    found = pipeline.solve_extremal(problem, Budget.of(BUDGET))
    assert found.success
    spent = Budget.of(-1.0)
    checked = pipeline.check_optimality(found, problem, spent)
    assert checked.status == 'approximate' and not checked.success and checked.has_plan
    assert 'did not finish' in checked.message
    assert checked.optimality_check['checks'][-1]['passed'] is None


def test_a_proven_balanced_plan_reports_its_gap():
    result = plan(*PATH1, 1.0)
    assert result.success and result.balance_gap is not None
    assert result.balance_gap == pytest.approx(result.objective / result.objective_unbalanced)
    fixed = plan(*PATH1, 1.0, mode='fixed')
    assert fixed.balance_gap is None


@pytest.mark.parametrize('value', [-1e-3, float('nan')])
def test_a_bad_balance_tolerance_is_refused(value):
    with pytest.raises(ValueError, match='balance_tolerance must be finite and >= 0'):
        plan(*PATH1, 1.0, balance_tolerance=value)


def test_the_cli_exits_1_with_the_approximate_plan(tmp_path):
    """`cable-balance-plan --json` of an approximate plan: exit 1, the plan on stdout."""
    code = ('import sys; from cable_balance_planner.core.planning import pipeline, stages; '
            'full = pipeline.extremal_stages; '
            'pipeline.extremal_stages = lambda p: (stages.coarse_direct, '
            'stages.fixed_at_coarse_masses) if p.balanced else full(p); '
            'from cable_balance_planner.cli import main; sys.exit(main(sys.argv[1:]))')
    config = tmp_path / 'robot.yaml'
    config.write_text('cable_balance_planner:\n  ros__parameters:\n    solver:\n'
                      '      balance_tolerance: 0.0\n      time_budget: 30.0\n')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, '-c', code, '--start', *map(str, PATH1[0]),
                           '--goal', *map(str, PATH1[1]), '--final-time', '3', '--json',
                           '--samples', '3', '--config', str(config)],
                          capture_output=True, text=True, timeout=300, cwd=root)
    assert proc.returncode == 1, proc.stderr
    out = json.loads(proc.stdout)
    assert out['status'] == 'approximate' and out['balance_gap'] > 0.0
    assert len(out['trajectory']['t']) == 3
