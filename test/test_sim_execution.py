"""
Plans executed in the simulator: tracking, measured tensions, open loop, slack, saturation.

The references are the plans themselves (their motion and eq. (15) tensions) and the
planner's limit checks: a plan the limits reject for a cable that would push must show
that cable slack when executed, one that keeps the limits must not.
"""

from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import RobotParameters
from cable_balance_planner.sim import simulate
import numpy as np
import pytest

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
UNLIMITED = RobotParameters().without_limits()


@pytest.fixture(scope='module')
def path1():
    plans = {mode: plan(*PATH1, mode=mode, compare=False) for mode in ('balanced', 'fixed')}
    for result in plans.values():
        assert result.success, result.message
    return plans


@pytest.mark.parametrize('mode', ['balanced', 'fixed'])
def test_path1_is_tracked_within_a_millimetre_with_the_planned_tensions(path1, mode):
    run = simulate(path1[mode], hold_time=0.2)
    assert run.max_position_error < 1e-3, run.max_position_error
    # the measured tensions are the planned ones within 1 % or 0.1 N over the whole motion
    assert run.tensions_agree, (run.max_tension_error, run.max_relative_tension_error)
    assert run.slack_events == [] and not run.saturated.any()
    # the goal is held at rest, within the PD's offset: after the last point the drivers
    # feed forward its effort (as joint_trajectory_controller), the plan's tau(tf), which
    # holds the final deceleration, not the statics
    assert np.linalg.norm(run.X[:, -1] - PATH1[1]) < 1e-3
    assert np.linalg.norm(run.X_dot[:, -1]) < 1e-3


@pytest.mark.parametrize('mode', ['balanced', 'fixed'])
def test_open_loop_execution_drifts_by_the_measured_end_point_error(path1, mode):
    """Feed-forward only for 1 s: the end point is off by well under a centimetre."""
    closed = simulate(path1[mode])
    run = simulate(path1[mode], feedback=False)
    # measured on this model: 0.80 mm balanced, 0.70 mm fixed (1 ms steps)
    assert 1e-5 < run.end_position_error < 2e-3, run.end_position_error
    assert closed.end_position_error < 0.1 * run.end_position_error
    assert run.slack_events == []


def test_unconstrained_plans_that_push_show_slack_and_the_limited_ones_do_not(path1):
    """
    Unbalanced Path 1 without limits has cable 2 push at the start (test_limits.py).

    Executed, that cable goes slack there; the same task planned within the default limits
    (T >= 0) runs without a slack event.
    """
    free = plan(*PATH1, mode='fixed', robot=UNLIMITED, compare=False)
    assert free.success and np.min(free.min_tension) < -0.05
    run = simulate(free, robot=RobotParameters())
    cables = {event['cable'] for event in run.slack_events}
    assert cables == {2}, run.slack_events
    assert run.slack_events[0]['t_start'] < 0.05
    assert simulate(path1['fixed']).slack_events == []


def test_a_faster_unconstrained_move_slackens_more():
    """Path 1 in 0.6 s without limits needs cable 2 to push for longer: longer slack."""
    free = plan(PATH1[0], PATH1[1], 0.6, mode='fixed', robot=UNLIMITED, compare=False)
    assert free.success and np.min(free.min_tension) < -1.0
    run = simulate(free, robot=RobotParameters())
    slack_time = sum(e['samples'] for e in run.slack_events) * 1e-3
    assert slack_time > 0.02 and run.max_position_error > 1e-3


def test_saturated_motors_track_worse(path1):
    result = path1['balanced']
    peak = float(np.max(result.max_abs_torque))
    weak = RobotParameters(max_torque=0.8 * peak)
    run = simulate(result, robot=weak)
    assert run.saturated.any()
    assert np.max(np.abs(run.tau)) <= 0.8 * peak + 1e-12
    assert run.max_position_error > simulate(result).max_position_error


def test_a_failed_plan_cannot_be_simulated():
    result = plan(*PATH1, time_budget=1e-3)
    assert not result.success
    with pytest.raises(ValueError, match='the plan has no trajectory'):
        simulate(result)
