"""RobotParameters validation and the workspace check of plan requests."""

import math

from cable_balance_planner.core.model.robot import paper_robot, RobotParameters
import numpy as np
import pytest

BAD_ROBOTS = [
    ({'anchors': ((0, 0, 1), (1, 0, 1))},
     r'anchors must have shape \(n, 3\) with n >= 3, got \(2, 3\)'),
    ({'anchors': ((0, 0, 1), (1, 0, 1), (0, 1, math.nan))}, r'anchors must be finite'),
    ({'anchors': 'triangle'}, r'anchors must be a list of \[x, y, z\] points'),
    ({'mass': 0.0}, r'mass must be finite and > 0, got 0.0'),
    ({'pulley_radius': -0.03}, r'pulley_radius must be finite and > 0, got -0.03'),
    ({'pulley_inertia': -1e-3}, r'pulley_inertia must be finite and >= 0, got -0.001'),
    ({'damping': math.inf}, r'damping must be finite and >= 0, got inf'),
    ({'gravity': math.nan}, r'gravity must be finite and > 0, got nan'),
    ({'counterweight_max': math.nan}, r'counterweight_max must be >= 0'),
    ({'min_tension': math.inf}, r'min_tension must be a number of N or -inf, got inf'),
    ({'min_tension': 5.0, 'max_tension': 5.0},
     r'max_tension must be > min_tension \(5 N\) or inf, got 5.0'),
    ({'max_torque': (1.0, 2.0)}, r'max_torque must be one number or 3 numbers \(N m\)'),
    ({'max_torque': 0.0}, r'max_torque must be > 0 N m \(inf: none\), got 0.0'),
    ({'min_height': 1.5}, r'min_height must be below the lowest anchor height 1.5 m'),
    ({'min_height': math.nan}, r'min_height must be below the lowest anchor height'),
]


def test_limits_are_normalised_and_switch_off():
    robot = RobotParameters(max_torque=2.0, min_tension=-math.inf, min_height=-math.inf)
    assert robot.max_torque == (2.0, 2.0, 2.0) and robot.has_limits
    np.testing.assert_array_equal(robot.tau_max, [2.0, 2.0, 2.0])
    off = paper_robot().without_limits()
    assert not off.has_limits and off.mass == paper_robot().mass
    assert paper_robot().has_limits        # the default floor and min_tension = 0


@pytest.mark.parametrize('kwargs, message', BAD_ROBOTS)
def test_invalid_robot_parameters(kwargs, message):
    with pytest.raises(ValueError, match=f'^{message}'):
        RobotParameters(**kwargs)


def test_robot_is_frozen_and_hashable():
    robot = paper_robot()
    with pytest.raises(AttributeError):
        robot.mass = 4.0
    assert hash(robot) == hash(paper_robot()) and robot == paper_robot()
    assert robot.n_cables == 3
    np.testing.assert_allclose(robot.L0, np.linalg.norm(robot.P, axis=1))


@pytest.mark.parametrize('X, message', [
    ((0.0, 0.0, 1.5), 'must be below the lowest anchor height 1.5 m'),
    ((0.0, 0.0, 1.4995), 'must be below the lowest anchor height'),
    ((0.0, -0.58, 0.5), "must lie inside the anchors' horizontal hull"),
    ((1.0, 0.0, 0.5), "must lie inside the anchors' horizontal hull"),
    ((0.0, 0.0, math.inf), 'must be finite'),
    ((0.0, 0.0, -0.01), r'z = -0.01 m is below the floor min_height = 0 m'),
    ((0.0, 0.0, -1e308), r'is below the floor min_height = 0 m'),
    ((0.0, 0.0, 0.5, 1.0), r'must be three numbers \[x, y, z\], got shape \(4,\)'),
])
def test_positions_outside_the_workspace(X, message):
    with pytest.raises(ValueError, match=message):
        paper_robot().check_position(X, 'goal')


def test_positions_inside_the_workspace():
    robot = paper_robot()
    for X in ((0.0, 0.0, 0.0), (0.5, -0.3, 1.1), (0.0, 1.1, 0.2), (0.0, 0.0, 1.49)):
        np.testing.assert_array_equal(robot.check_position(X), X)
    no_floor = RobotParameters(min_height=-math.inf)
    np.testing.assert_array_equal(no_floor.check_position((0.0, 1.1, -3.0)), (0.0, 1.1, -3.0))
