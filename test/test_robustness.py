"""
The audit tasks of the robustness issue: each converges, and to the better minimum.

The tasks come from an audit of the core with seeded random tasks: near the anchor plane
the minimum-jerk guess is far from the optimum (which dives), a six-cable balanced task
returned a non-minimal extremal (J = 0.4060 where the optimum is 0.2494), and on the paper
robot J(mc) has two minima for a slow move (0.0583 and 0.0758).
"""

import math
from types import SimpleNamespace

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.indirect.guess import coarse_guess
from cable_balance_planner.core.model.ends import Ends
from cable_balance_planner.core.planning import outcome, problem as planning, stages
import direct_reference as ref
import numpy as np
import pytest

# Accuracy and the chosen minimum are tested, not speed (benchmarks/bench_robustness.py).
BUDGET = 30.0
SIX = tuple((1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
            for k in range(6))
FOUR = ((1.0, 1.0, 1.6), (-1.0, 1.0, 1.6), (-1.0, -1.0, 1.6), (1.0, -1.0, 1.6))


def assert_a_motion_the_robot_can_make(result, start, goal, samples, residual_tol=1e-8):
    """
    Check a plan against the oracle's model; return its samples.

    The torques drive the motion (eq. 18), every cable pulls, rest at both ends.
    """
    robot = result.robot
    params = (robot.mass, robot.pulley_radius, robot.pulley_inertia, robot.damping,
              robot.gravity)
    sample = result.sample(samples)
    residual = ref.inverse_dynamics_residual(robot.P, *params, result.counterweights,
                                             sample.X, sample.X_dot, sample.X_ddot,
                                             sample.tau)
    assert np.abs(residual).max() < residual_tol
    T = ref.tensions(robot.P, *params, result.counterweights, sample.X, sample.X_dot,
                     sample.X_ddot, sample.tau)
    assert T.min() >= -1e-6
    np.testing.assert_allclose(sample.X[:, [0, -1]], np.array([start, goal]).T, atol=1e-6)
    np.testing.assert_allclose(sample.X_dot[:, [0, -1]], 0.0, atol=1e-6)
    return sample


def coarse_stage(robot, start, goal, tf):
    """Solve a balanced task coarsely as the planner does; return what its stages take."""
    options = planning.make_options({'time_budget': BUDGET})
    start, goal = np.array(start), np.array(goal)
    problem = planning.build_problem(robot, Ends(start, goal), tf, 'balanced', None, options)
    budget = planning.Budget.of(BUDGET)
    coarse = stages.coarse_solve(problem, budget)
    assert coarse.success, coarse.message
    return SimpleNamespace(problem=problem, budget=budget, options=options, start=start,
                           goal=goal, tf=tf, coarse=coarse)


def globalised_from_coarse(robot, start, goal, tf):
    """Run the globalisation of a balanced task from its coarse solve; return it all."""
    stage, tried = coarse_stage(robot, start, goal, tf), []
    result = stages.globalise(stage.problem, stage.budget, coarse=stage.coarse, tried=tried)
    return result, tried, stage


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
    start, goal, tf = (0.1877, -0.0979, 0.5931), (0.2294, -0.4108, 1.4448), 10.6154
    robot = RobotParameters()
    result, _, stage = globalised_from_coarse(robot, start, goal, tf)
    options = stage.options
    assert result is not None and result.success and result.limits_feasible
    assert result.objective < stage.coarse.objective
    free = (result.counterweights > 0.0) & (result.counterweights < robot.counterweight_max)
    assert free.any()
    assert np.all(np.abs(result.dJ_dmc[free]) <= options.kkt_tol)
    fixed = plan(start, goal, tf, mode='fixed', counterweights=result.counterweights,
                 compare=False, time_budget=BUDGET)
    # two solves at the default tol agree in J to ~2e-6 (Heuristics.minimality_tol: 1e-5)
    assert fixed.success and fixed.objective >= result.objective * (1 - 1e-5)


def test_a_slow_four_cable_balanced_move_is_answered_within_the_objective_floor():
    """
    Square robot, tf 11.1 s, balanced, default limits: a task the bench's set failed on.

    The counterweights that balance more than three cables form a family along which J is
    flat (the balanced BVP is singular in them); the fixed-mode optimum at the coarse
    masses has J within the objective floor (1e-6 of the unbalanced minimum-jerk effort)
    above the bound J >= 0, so no masses can do better by more than that: it is the answer.
    (The hexagon robot's slow tasks end there too; the four-cable robot's limits library is
    built by the other tests already.)
    """
    robot = RobotParameters(anchors=FOUR)
    start, goal, tf = (-0.0577, -0.1235, 0.8194), (-0.3666, -0.7278, 1.1063), 11.1426
    result = plan(start, goal, tf, robot=robot, compare=False, time_budget=BUDGET)
    assert result.success and result.limits_feasible, result.message
    check = result.optimality_check
    assert check['level'] == 'objective_floor' and check['checks'][0]['passed']
    # the floor, computed here: minimum-norm torques of the minimum-jerk motion with mc = 0
    params = (robot.mass, robot.pulley_radius, robot.pulley_inertia, robot.damping,
              robot.gravity)
    t = np.linspace(0.0, tf, 2001)
    s = t / tf
    d = (np.array(goal) - np.array(start))[:, None]
    X = np.array(start)[:, None] + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    X_dot = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / tf
    X_ddot = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / tf ** 2
    M_t, N_t, G_t, J = ref.model_terms(robot.P, *params, np.zeros(4), X, X_dot)
    rhs = np.einsum('kij,jk->ik', M_t, X_ddot) + N_t + G_t
    tau = -np.einsum('kni,kij,jk->nk', J, np.linalg.inv(np.einsum('kni,knj->kij', J, J)),
                     rhs)
    power = np.sum(tau ** 2, axis=0)
    effort = np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t))
    assert check['checks'][0]['floor'] == pytest.approx(1e-6 * effort, rel=1e-3)
    assert 0.0 < result.objective <= 1e-6 * effort
    assert_a_motion_the_robot_can_make(result, start, goal, 1001, residual_tol=1e-9)
    assert np.all(result.counterweights >= 0.0)
    assert np.all(result.counterweights <= robot.counterweight_max)


# The paper's Path 1, which the audit found failing balanced at tf = 10, 20 and 30 s and
# fixed from tf = 15 s. Direct references (direct_reference.solve_direct, mc = 0,
# T >= 0, z >= 0, tol 1e-9; N = 60 / N = 120): tf = 15 s 6.259138 / 6.259028, tf = 30 s
# 12.467731 / 12.466390 (N m)^2 s. They take 70-170 s each (RK6 substeps over a long
# motion), so they are stored here rather than re-run.
PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3))
PATH1_FIXED_DIRECT = {15.0: 6.259028, 30.0: 12.466390}


@pytest.mark.parametrize('tf', sorted(PATH1_FIXED_DIRECT))
def test_path_1_converges_slowly_in_fixed_mode_to_the_direct_optimum(tf):
    result = plan(*PATH1, tf, mode='fixed', compare=False, time_budget=BUDGET)
    assert result.success and result.limits_feasible, result.message
    assert result.objective == pytest.approx(PATH1_FIXED_DIRECT[tf], rel=1e-4)


@pytest.mark.parametrize('tf', [10.0, 20.0, 30.0])
def test_path_1_converges_slowly_in_balanced_mode(tf):
    """Slow enough, Path 1 balances to the objective floor: a real motion with J ~ 0."""
    result = plan(*PATH1, tf, compare=False, time_budget=BUDGET)
    assert result.success and result.limits_feasible, result.message
    # found within the floor, or by the fast path and then checked
    assert result.optimality_check['level'] in ('objective_floor', 'checked')
    robot = result.robot
    floor = outcome.objective_floor(planning.build_problem(
        robot, Ends(np.array(PATH1[0]), np.array(PATH1[1])), tf, 'balanced', None,
        planning.make_options({})))
    assert 0.0 <= result.objective <= floor
    sample = assert_a_motion_the_robot_can_make(result, *PATH1, 2001)
    # J is the integral of the sampled torques squared (trapezoid, 2001 samples)
    power = np.sum(np.asarray(sample.tau) ** 2, axis=0)
    J = np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(sample.t))
    assert J <= 2.0 * floor


def test_a_six_cable_balanced_move_is_a_kkt_point_with_three_masses_freed():
    """
    Hexagon robot, tf 3.27 s, balanced, default limits: a task the bench's set failed on.

    The fixed-mode optimum at the coarse masses is not balanced (J = 3.84e-5, above the
    objective floor of 3.9e-6), and with all six masses free the balanced BVP is nearly
    singular (it takes 14 s). With the three of steepest dJ/dmc freed it converges at
    once, and there the three held ones have dJ/dmc = 0 as well: a KKT point of the whole
    balanced problem, J = 3.7992e-5. It is a local minimum: the direct oracle
    (direct_reference.solve_direct, T >= 0, z >= 0, balanced) finds the same one at N = 60
    (3.79855e-5, 22 s) and another, 4 % lower, at N = 120 (3.6348e-5 at quite different
    masses, 26 s): the masses that balance six cables form a family with several minima.
    """
    robot = RobotParameters(anchors=SIX)
    start, goal, tf = (0.2704, 0.0272, 1.3137), (0.27, 0.2786, 0.9954), 3.2727
    result, tried, stage = globalised_from_coarse(robot, start, goal, tf)
    options = stage.options
    assert result is not None and result.success and result.limits_feasible, tried
    assert not any(stage.startswith('balanced mode from the coarse') for stage in tried)
    fixed_J = float(tried[-1].split('J = ')[1].rstrip(')'))
    assert result.objective < fixed_J
    mc = result.counterweights
    assert np.all((mc > 0.0) & (mc < robot.counterweight_max))
    assert np.all(np.abs(result.dJ_dmc) <= options.kkt_tol)
    assert result.active_bounds == []
    assert_a_motion_the_robot_can_make(result, start, goal, 1001)
    # the fixed-mode optimum at the returned masses is the same: J is stationary in mc
    fixed = plan(start, goal, tf, mode='fixed', counterweights=mc, robot=robot,
                 compare=False, time_budget=BUDGET)
    assert fixed.success and fixed.objective >= result.objective * (1 - 1e-5)


def test_three_masses_freed_without_a_kkt_point_are_not_the_answer():
    """Hexagon, tf 4.28 s: the held masses keep a gradient, so the stage passes it on."""
    robot = RobotParameters(anchors=SIX)
    stage = coarse_stage(robot, (-0.3201, 0.1231, 0.8193), (0.1109, 0.2425, 1.4909), 4.284)
    problem, budget, options = stage.problem, stage.budget, stage.options
    guess = coarse_guess(stage.coarse, robot, balanced=True)
    fixed = stages.from_coarse_guess(
        problem.fixed(guess.mc), budget, stage.coarse,
        SimpleNamespace(sol=guess.sol, mc=guess.mc, free=np.zeros(6, bool)))
    assert fixed is not None and fixed.success
    answer, how = stages.release_block(fixed, problem, budget)
    assert answer is None and how == 'no KKT point'
    # what it declined: the three steepest masses freed converge, the others keep
    # |dJ/dmc| above the KKT tolerance, and J is above the objective floor
    free = np.zeros(6, bool)
    free[np.argsort(-np.abs(fixed.dJ_dmc))[:3]] = True
    block = stages.rebalance(fixed, problem, budget, free)
    assert block is not None and block.success
    assert np.max(np.abs(block.dJ_dmc[~free])) > options.kkt_tol
    assert block.objective > outcome.objective_floor(problem)
