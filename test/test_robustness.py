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


def test_a_slow_balanced_move_converges_through_the_fixed_mode_stage():
    """
    Paper robot, tf 10.6 s, balanced, default limits: from the bench's seeded set (seed 7).

    The balanced BVP started from the coarse direct solution wanders off in the masses and
    exhausts the mesh; the globalisation therefore first solves the fixed-mode problem at
    the coarse masses and then releases them. The answer is a minimum for its own masses,
    KKT in the masses holds, and it is below the coarse J it started from. (The direct
    method with N = 200 and its multi-start finds 0.089578 on this task, the indirect
    answer 0.089577: benchmarks/bench_robustness.py --paper 60.)
    """
    from cable_balance_planner.core import planner
    start, goal, tf = (0.1877, -0.0979, 0.5931), (0.2294, -0.4108, 1.4448), 10.6154
    robot = RobotParameters()
    system, model = planner.load_models(robot)
    options = planner.make_options({'time_budget': BUDGET})
    deadline = planner.time.perf_counter() + BUDGET
    coarse, deadline = planner._coarse_solve(robot, np.array(start), np.array(goal), tf, None,
                                             deadline)
    assert coarse.success, coarse.message
    result = planner._globalised(system, model, np.array(start), np.array(goal), tf,
                                 'balanced', None, options, deadline, coarse=coarse)
    assert result is not None and result.success and result.limits_feasible
    assert result.objective < coarse.objective
    free = (result.counterweights > 0.0) & (result.counterweights < robot.counterweight_max)
    assert free.any()
    assert np.all(np.abs(result.dJ_dmc[free]) <= options.kkt_tol)
    fixed = plan(start, goal, tf, mode='fixed', counterweights=result.counterweights,
                 compare=False, time_budget=BUDGET)
    # two solves at the default tol agree in J to ~2e-6 (planner.MINIMALITY_TOL: 1e-5)
    assert fixed.success and fixed.objective >= result.objective * (1 - 1e-5)
