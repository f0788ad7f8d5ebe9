"""
The pulley motor drivers: interpolation, timing, replacement, refusals, PD and saturation.

References: polynomials the interpolation must reproduce exactly, and
joint_trajectory_controller's documented behaviour (stamp 0 = start now, a later stamp =
start then, a new trajectory replaces the rest of the current one from its first point).
"""

from types import SimpleNamespace

from builtin_interfaces.msg import Time
from cable_balance_planner import plan
from cable_balance_planner.ros.messages import pulley_trajectory
from cable_balance_planner.sim import (MotorDriver, parse_trajectory, plan_trajectory,
                                       PulleyTrajectory, TrajectoryRefused)
import numpy as np
from numpy.testing import assert_allclose
import pytest
from std_msgs.msg import Header


def polynomial_trajectory(degree, fields, stamp=0.0, t=(0.0, 0.4, 1.0, 1.3)):
    """Return a 2-joint trajectory sampled from a polynomial of `degree`, and the polynomial."""
    rng = np.random.default_rng(degree)
    coeffs = rng.normal(size=(2, degree + 1))
    poly = [np.polynomial.Polynomial(c) for c in coeffs]
    t = np.array(t)
    values = {
        'positions': np.array([[p(tk) for p in poly] for tk in t]),
        'velocities': np.array([[p.deriv()(tk) for p in poly] for tk in t]),
        'accelerations': np.array([[p.deriv(2)(tk) for p in poly] for tk in t]),
        'effort': np.array([[1.0 + tk, -2.0 * tk] for tk in t]),
    }
    kept = {name: values[name] if name in fields else None
            for name in ('velocities', 'accelerations', 'effort')}
    return PulleyTrajectory(stamp=stamp, t=t, positions=values['positions'], **kept), poly


@pytest.mark.parametrize('degree, fields', [
    (5, ('velocities', 'accelerations', 'effort')),     # quintic
    (3, ('velocities', 'effort')),                      # cubic
    (1, ('effort',)),                                   # linear
])
def test_interpolation_reproduces_the_polynomial_it_is_sampled_from(degree, fields):
    trajectory, poly = polynomial_trajectory(degree, fields)
    for s in np.linspace(0.0, 1.3, 27):
        beta, rate, effort = trajectory.sample(s)
        assert_allclose(beta, [p(s) for p in poly], atol=1e-12)
        if s < 1.3:
            assert_allclose(rate, [p.deriv()(s) for p in poly], atol=1e-10)
        assert_allclose(effort, [1.0 + s, -2.0 * s], atol=1e-12)   # linear effort


def test_after_the_last_point_the_driver_holds_it():
    trajectory, poly = polynomial_trajectory(5, ('velocities', 'accelerations', 'effort'))
    driver = MotorDriver(2, [0.0, 0.0])
    driver.submit(trajectory, now=0.0)
    beta, rate, effort = driver.setpoint(5.0)
    assert_allclose(beta, [p(1.3) for p in poly])
    assert_allclose(rate, [0.0, 0.0])
    assert_allclose(effort, [2.3, -2.6])


def test_stamp_zero_starts_now_and_a_later_stamp_then():
    trajectory, poly = polynomial_trajectory(5, ('velocities', 'accelerations'))
    hold = [0.1, 0.2]
    driver = MotorDriver(2, hold, [0.5, 0.5])
    assert driver.submit(trajectory, now=2.0) == 2.0
    assert_allclose(driver.setpoint(2.7)[0], [p(0.7) for p in poly], atol=1e-12)
    later = PulleyTrajectory(**{**trajectory.__dict__, 'stamp': 10.0})
    driver = MotorDriver(2, hold, [0.5, 0.5])
    assert driver.submit(later, now=2.0) == 10.0
    beta, rate, effort = driver.setpoint(9.9)       # not started: holding
    assert_allclose(beta, hold)
    assert_allclose(effort, [0.5, 0.5])
    assert_allclose(driver.setpoint(10.7)[0], [p(0.7) for p in poly], atol=1e-12)


def test_a_new_trajectory_replaces_the_rest_of_the_current_one_at_its_first_point():
    first, poly_first = polynomial_trajectory(5, ('velocities', 'accelerations'))
    second = PulleyTrajectory(stamp=0.5, t=np.array([0.2, 0.6]),
                              positions=np.array([[1.0, 2.0], [3.0, 4.0]]))
    driver = MotorDriver(2, [0.0, 0.0])
    driver.submit(first, now=0.0)
    assert driver.submit(second, now=0.3) == pytest.approx(0.7)
    # the current one goes on until the new one's first point is due
    assert_allclose(driver.setpoint(0.69)[0], [p(0.69) for p in poly_first], atol=1e-12)
    assert_allclose(driver.setpoint(0.7)[0], [1.0, 2.0])
    assert_allclose(driver.setpoint(0.9)[0], [2.0, 3.0])
    # one due earlier than a queued one replaces the queued one as well
    driver = MotorDriver(2, [0.0, 0.0])
    driver.submit(first, now=0.0)
    driver.submit(second, now=0.1)
    third = PulleyTrajectory(stamp=0.4, t=np.array([0.0, 1.0]),
                             positions=np.array([[5.0, 5.0], [6.0, 6.0]]))
    driver.submit(third, now=0.2)
    assert_allclose(driver.setpoint(1.0)[0], [5.6, 5.6])


def test_torque_is_feed_forward_plus_pd_saturated():
    trajectory = PulleyTrajectory(stamp=0.0, t=np.array([0.0, 1.0]),
                                  positions=np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]),
                                  velocities=np.zeros((2, 3)),
                                  effort=np.array([[0.2, 0.2, 0.2], [0.2, 0.2, 0.2]]))
    driver = MotorDriver(3, np.zeros(3), kp=10.0, kd=2.0, max_torque=[5.0, 1.0, 5.0])
    driver.submit(trajectory, now=0.0)
    tau = driver.torque(0.5, np.array([0.9, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    assert_allclose(tau, [0.2 + 10.0 * 0.1, 1.0, 0.2 - 2.0])
    assert driver.saturated.tolist() == [False, True, False]
    open_loop = MotorDriver(3, np.zeros(3), feedback=False)
    open_loop.submit(trajectory, now=0.0)
    assert_allclose(open_loop.torque(0.5, np.full(3, 9.0), np.full(3, 9.0)), [0.2] * 3)


def message(names=('pulley_1', 'pulley_2', 'pulley_3'), times=(0.0, 0.5), positions=None,
            velocities=None, stamp=0.0):
    points = []
    for k, tk in enumerate(times):
        points.append(SimpleNamespace(
            time_from_start=tk,
            positions=[0.1 * k] * 3 if positions is None else positions[k],
            velocities=[] if velocities is None else velocities[k],
            accelerations=[], effort=[]))
    return SimpleNamespace(joint_names=list(names), points=points,
                           header=SimpleNamespace(stamp=stamp))


@pytest.mark.parametrize('msg, match', [
    (message(names=('pulley_1', 'pulley_2')), 'joint names must be pulley_1, pulley_2, '
                                              'pulley_3'),
    (message(names=('pulley_1', 'pulley_2', 'cable_3')), 'joint names'),
    (message(names=('pulley_1', 'pulley_1', 'pulley_2')), 'joint names'),
    (message(times=()), 'no points'),
    (message(times=(0.0, 0.5, 0.5)), 'strictly increasing'),
    (message(times=(0.6, 0.5)), 'strictly increasing'),
    (message(times=(-0.1, 0.5)), '>= 0'),
    (message(times=(0.0, float('nan'))), 'finite'),
    (message(positions=[[0.0, float('nan'), 0.0], [0.0] * 3]), 'positions must be finite'),
    (message(positions=[[0.0, 0.0], [0.0, 0.0]]), 'every point needs 3 positions'),
    (message(velocities=[[0.0] * 3, [0.0] * 2]), '3 velocities or none'),
    (message(velocities=[[0.0] * 3, [float('inf')] * 3]), 'velocities must be finite'),
])
def test_bad_trajectories_are_refused_with_the_reason(msg, match):
    with pytest.raises(TrajectoryRefused, match=match):
        parse_trajectory(msg, 3)
    driver = MotorDriver(3, np.zeros(3))
    with pytest.raises(TrajectoryRefused, match=match):
        driver.submit(msg, now=0.0)
    assert_allclose(driver.setpoint(0.2)[0], np.zeros(3))     # nothing changed


def test_a_trajectory_that_ended_before_now_is_refused():
    driver = MotorDriver(3, np.zeros(3))
    with pytest.raises(TrajectoryRefused, match='ended 1.500 s ago'):
        driver.submit(message(stamp=1.0), now=3.0)


def test_joints_in_another_order_are_reordered():
    msg = message(names=('pulley_3', 'pulley_1', 'pulley_2'),
                  positions=[[3.0, 1.0, 2.0], [3.0, 1.0, 2.0]])
    assert_allclose(parse_trajectory(msg, 3).positions[0], [1.0, 2.0, 3.0])


def test_the_planners_message_is_the_plans_trajectory():
    """The node's ~/pulley_trajectory message parses to what simulate() hands the drivers."""
    result = plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, compare=False)
    samples = result.sample_rate(100.0)
    header = Header(stamp=Time(sec=12, nanosec=500000000), frame_id='world')
    parsed = parse_trajectory(pulley_trajectory(header, samples), 3)
    direct = plan_trajectory(result, 100.0)
    assert parsed.stamp == 12.5
    assert_allclose(parsed.t, direct.t, atol=1e-9)
    for name in ('positions', 'accelerations', 'effort'):
        assert_allclose(getattr(parsed, name), getattr(direct, name), atol=1e-12)
    # the message's first and last velocities are exactly rest
    assert_allclose(parsed.velocities[1:-1], direct.velocities[1:-1], atol=1e-12)
    assert_allclose(parsed.velocities[[0, -1]], 0.0)
