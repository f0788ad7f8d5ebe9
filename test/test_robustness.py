"""
The audit tasks of the robustness issue: each converges, and to the better minimum.

The tasks come from an audit of the core with seeded random tasks: near the anchor plane
the minimum-jerk guess is far from the optimum (which dives), a six-cable balanced task
returned a non-minimal extremal (J = 0.4060 where the optimum is 0.2494), and on the paper
robot J(mc) has two minima for a slow move (0.0583 and 0.0758).
"""

import math

from cable_balance_planner import plan, RobotParameters
import direct_reference as ref
import numpy as np
import pytest

# Accuracy and the chosen minimum are tested, not speed (benchmarks/bench_robustness.py).
BUDGET = 30.0
SIX = tuple((1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
            for k in range(6))


def test_near_the_anchor_plane_the_fixed_task_converges_to_the_direct_optimum():
    start, goal, tf = (-0.2639, 0.0118, 1.3987), (-0.0585, -0.0103, 1.3135), 2.2237
    result = plan(start, goal, tf, mode='fixed', compare=False, time_budget=BUDGET)
    assert result.success, result.message
    robot = result.robot
    direct = ref.solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                              robot.damping, robot.gravity, start, goal, tf,
                              counterweights=np.zeros(3), min_tension=0.0, min_height=0.0,
                              n_intervals=120, tol=1e-9)
    assert direct.success
    assert result.objective <= direct.objective * (1 + 1e-4)
    assert result.objective == pytest.approx(direct.objective, rel=1e-4)
    # the optimum dives far below the straight path
    assert np.min(result.sample(401).X[2]) < 0.5


def test_a_non_minimal_six_cable_extremal_is_detected_and_replaced():
    robot = RobotParameters(anchors=SIX).without_limits()
    result = plan((-0.346, -0.6619, 1.1017), (0.6828, 0.5688, 1.3179), 1.1272, robot=robot,
                  compare=False, time_budget=BUDGET)
    assert result.success, result.message
    assert result.objective <= 0.2494 * (1 + 1e-4)
    check = result.optimality_check
    assert check['level'] == 'checked' and check['replaced']
    assert check['checks'][0]['passed'] is False     # the extremal first found is not minimal
    # and the answer is a minimum for its own masses
    fixed = plan((-0.346, -0.6619, 1.1017), (0.6828, 0.5688, 1.3179), 1.1272, mode='fixed',
                 counterweights=result.counterweights, robot=robot, compare=False,
                 time_budget=BUDGET)
    assert fixed.objective >= result.objective * (1 - 1e-6)


def test_of_two_minima_in_the_masses_the_better_one_is_returned():
    result = plan((-0.6049, -0.1171, 0.9082), (0.3746, -0.4485, 1.2368), 2.1133,
                  compare=False, time_budget=BUDGET)
    assert result.success, result.message
    assert result.objective < 0.0583 * (1 + 1e-3)
    assert result.optimality_check['level'] == 'checked'
