"""
The coarse direct solve of `core.direct`: accuracy, co-states, limits, infeasibility, time.

References independent of the module: the paper's Tables 3-7, the indirect solver
(`plan`, a different method on the same model), the NumPy model of `numpy_model.py`, the
direct-method oracle of `direct_reference.py`, and finite differences of re-solved
objectives.
"""

from dataclasses import replace
import math
import re

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.direct import transcription
from cable_balance_planner.core.direct.direct import (fastest_coarse_time, solve_coarse,
                                                      solve_coarse_multistart)
from cable_balance_planner.core.model.robot import paper_robot
from direct_reference import solve_direct
import numpy as np
from numpy.testing import assert_allclose
import numpy_model as ref
import pytest

# (start, goal, tf, unbalanced J, balanced J, counterweights), paper Tables 2-7
PAPER_PATHS = {
    'path1': ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, 0.6186, 0.1600,
              (0.9420, 0.0908, 2.0961)),
    'path2': ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0, 1.5445, 0.1691,
              (1.7632, 2.8214, 2.4851)),
}
FREE = paper_robot().without_limits()
HEXAGON = RobotParameters(anchors=tuple(
    (1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
    for k in range(6)))
# issue 9's audit tasks: fixed mode mc = 0 near the anchor plane; six cables, balanced
NEAR_TOP = ((-0.2639, 0.0118, 1.3987), (-0.0585, -0.0103, 1.3135), 2.2237)
SIX_CABLES = ((-0.346, -0.6619, 1.1017), (0.6828, 0.5688, 1.3179), 1.1272)
SQUARE = RobotParameters(anchors=((1, 1, 1.6), (-1, 1, 1.6), (-1, -1, 1.6), (1, -1, 1.6)))
# a 0.8 m drop in 0.2 s needs more than free fall: a cable would have to push
DROP = ((0.0, 0.0, 1.1), (0.0, 0.0, 0.3), 0.2)


@pytest.fixture(scope='module')
def indirect():
    """Indirect solutions of the paper's paths without limits, both modes."""
    out = {}
    for name, (start, goal, tf, *_) in PAPER_PATHS.items():
        for mode in ('fixed', 'balanced'):
            result = plan(start, goal, tf, mode=mode, robot=FREE, compare=False)
            assert result.success, result.message
            out[name, mode] = result
    return out


def coarse(name, mode, robot=FREE, **options):
    start, goal, tf = PAPER_PATHS[name][:3]
    return solve_coarse(robot, start, goal, tf, mc_fixed=np.zeros(3) if mode == 'fixed'
                        else None, **options)


@pytest.mark.parametrize('mode', ['fixed', 'balanced'])
@pytest.mark.parametrize('name', PAPER_PATHS)
def test_paper_paths_match_indirect_solution_and_tables(indirect, name, mode):
    _, _, tf, J_unbalanced, J_balanced, mc_paper = PAPER_PATHS[name]
    result = coarse(name, mode)
    exact = indirect[name, mode]
    assert result.status == 'success', result.message
    assert result.t.shape == (31,) and result.X.shape == (3, 31)
    assert result.tau.shape == (3, 31) and result.psi_2.shape == (3, 31)
    assert abs(result.objective / exact.objective - 1.0) < 0.01
    paper_J = J_balanced if mode == 'balanced' else J_unbalanced
    assert abs(result.objective / paper_J - 1.0) < 0.01
    if mode == 'balanced':
        assert_allclose(result.mc, exact.counterweights, atol=0.02)
        assert_allclose(result.mc, mc_paper, atol=0.02)
    else:
        assert np.all(result.mc == 0.0)
    # co-states from the multipliers: psi = dJ/dx, the co-states of the indirect solution
    y = exact.state(result.t)
    for rows, estimate in ((slice(6, 9), result.psi_1), (slice(9, 12), result.psi_2)):
        scale = np.max(np.abs(y[rows]))
        assert np.max(np.abs(estimate - y[rows])) < 0.03 * scale
    # mu(t) = -integral dH/dmc: starts at 0; in balanced mode ends at 0 (eq. 37)
    assert np.all(result.mu[:, 0] == 0.0)
    scale = np.max(np.abs(y[12:]))
    assert np.max(np.abs(result.mu - y[12:])) < 0.03 * scale
    assert_allclose(result.state()[9:12], result.psi_2)


def test_collocation_satisfies_the_model_at_every_node():
    """Torques are the inverse dynamics of the motion (eq. 18, NumPy model), trapezoidal."""
    result = coarse('path2', 'balanced')
    h = np.diff(result.t)
    assert_allclose(np.diff(result.X, axis=1),
                    h / 2 * (result.X_dot[:, 1:] + result.X_dot[:, :-1]), atol=1e-9)
    assert_allclose(np.diff(result.X_dot, axis=1),
                    h / 2 * (result.X_ddot[:, 1:] + result.X_ddot[:, :-1]), atol=1e-9)
    for k in range(result.t.size):
        X, V, A = result.X[:, k], result.X_dot[:, k], result.X_ddot[:, k]
        M_t, N_t, G_t, J = ref.matrices(X, V, result.mc, FREE)
        assert_allclose(-J.T @ result.tau[:, k], M_t @ A + N_t + G_t, atol=1e-6)
    w = np.full(result.t.size, h[0])
    w[[0, -1]] /= 2
    assert_allclose(result.objective, np.sum(w * np.sum(result.tau ** 2, axis=0)),
                    rtol=1e-12)
    assert_allclose(result.X[:, [0, -1]].T, PAPER_PATHS['path2'][:2], atol=1e-12)
    assert_allclose(result.X_dot[:, [0, -1]], 0.0, atol=1e-12)


@pytest.mark.parametrize('limited', [False, True])
def test_mu_at_the_end_is_minus_the_gradient_of_the_objective(limited):
    """
    In fixed mode mu(tf) = -dJ/dmc (eq. 36): central differences of re-solved J.

    With active limits too: the multipliers of the tension rows enter mu.
    """
    start, goal, tf = PAPER_PATHS['path1'][:3]
    mc = np.array([0.5, 0.3, 1.2])
    robot = replace(paper_robot(), min_tension=8.0, max_torque=0.85) if limited else FREE
    result = solve_coarse(robot, start, goal, tf, mc_fixed=mc, tol=1e-10)
    assert result.status == 'success', result.message
    if limited:
        assert np.min(tensions(result, robot)) < 8.0 + 1e-6      # active
        assert np.max(np.abs(result.tau)) > 0.85 - 1e-6
    gradient = []
    for i in range(3):
        dm = np.zeros(3)
        dm[i] = 1e-4
        plus, minus = (solve_coarse(robot, start, goal, tf, mc_fixed=mc + s * dm,
                                    tol=1e-10, guess=result) for s in (1, -1))
        gradient.append((plus.objective - minus.objective) / 2e-4)
    assert_allclose(-result.mu[:, -1], gradient, rtol=1e-4, atol=1e-7)


def tensions(result, robot):
    return np.array([ref.tensions(result.X[:, k], result.X_dot[:, k], result.X_ddot[:, k],
                                  result.tau[:, k], result.mc, robot)
                     for k in range(result.t.size)]).T


@pytest.mark.parametrize('mode', ['fixed', 'balanced'])
def test_tension_and_torque_limits_hold_at_the_nodes(mode):
    free = coarse('path1', mode)
    peak = float(np.max(np.abs(free.tau)))
    robot = replace(paper_robot(), min_tension=5.0, max_tension=60.0, max_torque=0.9 * peak)
    result = coarse('path1', mode, robot=robot)
    assert result.status == 'success', result.message
    T = tensions(result, robot)                       # eq. (15) by the NumPy model
    assert np.min(T) >= 5.0 - 1e-6 and np.max(T) <= 60.0 + 1e-6
    assert np.max(np.abs(result.tau)) <= 0.9 * peak + 1e-6
    assert np.max(np.abs(result.tau)) > 0.9 * peak - 1e-6     # the torque limit is active
    assert result.objective > free.objective
    for k in range(0, 31, 5):
        X, V, A = result.X[:, k], result.X_dot[:, k], result.X_ddot[:, k]
        M_t, N_t, G_t, J = ref.matrices(X, V, result.mc, robot)
        assert_allclose(-J.T @ result.tau[:, k], M_t @ A + N_t + G_t, atol=1e-6)


def test_the_floor_holds_for_a_slow_move_that_would_dive_below_it():
    start, goal, tf = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 8.0
    free = solve_coarse(FREE, start, goal, tf, mc_fixed=np.zeros(3))
    assert free.status == 'success' and np.min(free.X[2]) < -0.1
    robot = replace(paper_robot(), min_height=0.0, min_tension=-math.inf)
    result = solve_coarse(robot, start, goal, tf, mc_fixed=np.zeros(3))
    assert result.status == 'success', result.message
    assert np.min(result.X[2]) >= -1e-9
    assert np.min(result.X[2]) < 1e-6                 # it rests on the floor
    assert free.objective < result.objective


def test_an_impossible_drop_is_infeasible_with_the_worst_violation():
    robot = paper_robot()                              # min_tension 0 N
    for mc_fixed in (np.zeros(3), None):
        result = solve_coarse(robot, *DROP, mc_fixed=mc_fixed)
        assert result.status == 'infeasible', result.message
        worst = result.violation
        assert worst.limit == 'min_tension' and worst.bound == 0.0
        assert worst.value < -1.0 and 0.0 <= worst.time <= DROP[2]
        assert worst.cable in (0, 1, 2)
        assert re.fullmatch(r'cable [123] would need -[0-9.e+]+ N at t = [0-9.e-]+ s with '
                            r'T_min = 0 N', result.message), result.message
        # the motion returned is the least-violation one: it does break the limit
        T = tensions(result, robot)
        assert_allclose(np.min(T), worst.value, rtol=1e-6)
        assert_allclose(result.t[np.argmin(np.min(T, axis=0))], worst.time)
        # and the value is the smallest relaxation of T_min that makes the drop possible
        for factor, status in ((1.02, 'success'), (0.98, 'infeasible')):
            relaxed = replace(robot, min_tension=factor * worst.value)
            assert solve_coarse(relaxed, *DROP, mc_fixed=mc_fixed).status == status
    # without the limit the same drop is a motion
    assert solve_coarse(FREE, *DROP, mc_fixed=np.zeros(3)).status == 'success'


def test_near_the_anchor_plane_the_diving_optimum_is_found():
    """Issue 9: the indirect method's guess fails here; the optimum dives to z = 0.05 m."""
    start, goal, tf = NEAR_TOP
    result = solve_coarse(paper_robot(), start, goal, tf, mc_fixed=np.zeros(3))
    assert result.status == 'success', result.message
    assert np.min(result.X[2]) < 0.1
    robot = paper_robot()
    oracle = solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                          robot.damping, robot.gravity, start, goal, tf,
                          counterweights=np.zeros(3), n_intervals=30, tol=1e-8)
    assert oracle.success
    assert abs(result.objective / oracle.objective - 1.0) < 0.01
    assert np.min(tensions(result, robot)) >= -1e-6


def test_six_cables_balanced_finds_at_least_the_issues_direct_optimum():
    """Issue 9: the indirect solver reported J = 0.4060 where a direct method finds 0.2494."""
    start, goal, tf = SIX_CABLES
    free = HEXAGON.without_limits()
    result = solve_coarse_multistart(free, start, goal, tf)
    assert result.status == 'success', result.message
    assert result.objective <= 0.2494 * 1.001
    assert len(result.attempts) == 3
    assert np.all(result.mc >= 0.0)
    assert np.max(result.X[2]) < 1.6                  # below the anchors all along
    for k in range(0, 31, 6):
        X, V, A = result.X[:, k], result.X_dot[:, k], result.X_ddot[:, k]
        M_t, N_t, G_t, J = ref.matrices(X, V, result.mc, free)
        assert_allclose(-J.T @ result.tau[:, k], M_t @ A + N_t + G_t, atol=1e-6)
    # with the default limits it converges too, within them
    limited = solve_coarse(HEXAGON, start, goal, tf)
    assert limited.status == 'success', limited.message
    assert np.min(tensions(limited, HEXAGON)) >= -1e-6


def test_the_multistart_keeps_the_better_local_minimum_in_the_masses():
    """Issue 9: J(mc) has two minima on this slow paper-robot task."""
    task = ((-0.6049, -0.1171, 0.9082), (0.3746, -0.4485, 1.2368), 2.1133)
    single = solve_coarse(FREE, *task)
    best = solve_coarse_multistart(FREE, *task)
    assert single.success and best.success
    assert best.objective < 0.9 * single.objective
    assert all('success' in line for line in best.attempts)


def test_fastest_coarse_time_is_the_feasibility_boundary():
    robot = paper_robot()
    start, goal = PAPER_PATHS['path1'][:2]
    for mc_fixed in (np.zeros(3), None):
        fastest = fastest_coarse_time(robot, start, goal, mc_fixed=mc_fixed)
        assert fastest.status == 'success', fastest.message
        tf = fastest.final_time
        assert 0.3 < tf < 1.0
        assert fastest.solution.status == 'success'
        below = solve_coarse(robot, start, goal, 0.97 * tf, mc_fixed=mc_fixed)
        above = solve_coarse(robot, start, goal, 1.03 * tf, mc_fixed=mc_fixed)
        assert below.status == 'infeasible' and above.status == 'success'
    assert fastest_coarse_time(FREE, start, goal).status == 'unbounded'
    floor_only = replace(FREE, min_height=0.0, max_tension=100.0)   # cables may push
    assert fastest_coarse_time(floor_only, start, goal).status == 'unbounded'


def test_fastest_coarse_time_of_a_robot_that_cannot_even_hold_the_load():
    robot = replace(paper_robot(), max_tension=5.0)                # m g = 29 N
    start, goal = PAPER_PATHS['path1'][:2]
    fastest = fastest_coarse_time(robot, start, goal, mc_fixed=np.zeros(3))
    assert fastest.status == 'infeasible', fastest.message
    assert math.isnan(fastest.final_time)
    assert re.search(r'no motion time keeps the limits: even in [0-9.]+ s cable [123] would '
                     r'need [0-9.]+ N at t = [0-9.]+ s with T_max = 5 N', fastest.message)


def test_bad_arguments_raise_one_line_errors():
    start, goal, tf = PAPER_PATHS['path1'][:3]
    for kwargs, text in (({'mc_fixed': [1.0, 2.0]}, 'mc_fixed must be 3'),
                         ({'mc_fixed': [1.0, -2.0, 0.0]}, 'mc_fixed must be 3'),
                         ({'intervals': 1}, 'intervals must be an integer >= 2'),
                         ({'guess': 'x'}, 'guess must be')):
        with pytest.raises(ValueError, match=text):
            solve_coarse(FREE, start, goal, tf, **kwargs)
    with pytest.raises(ValueError, match='final_time must be finite and > 0'):
        solve_coarse(FREE, start, goal, -1.0)
    with pytest.raises(ValueError, match='start must be three numbers'):
        solve_coarse(FREE, (0.0, 1.0), goal, tf)


def test_the_nlp_is_built_once_per_structure():
    coarse('path1', 'fixed')
    before = transcription.build_nlp.cache_info()
    robot = replace(FREE, mass=4.0, pulley_radius=0.04)
    start, goal = PAPER_PATHS['path2'][:2]
    result = solve_coarse(robot, start, goal, 1.5, mc_fixed=np.ones(3))
    assert result.success
    after = transcription.build_nlp.cache_info()
    assert after.misses == before.misses and after.hits > before.hits


def test_the_time_limit_stops_the_solve():
    start, goal, tf = NEAR_TOP
    result = solve_coarse(paper_robot(), start, goal, tf, mc_fixed=np.zeros(3),
                          time_limit=1e-4)
    assert result.status == 'failed'
    assert 'time limit' in result.message


def test_prepare_builds_what_a_solve_with_limits_needs():
    # a mesh no other test uses: every solver the solve needs must come from prepare
    transcription.prepare(3, 23)
    before = transcription.build_solver.cache_info()
    result = solve_coarse(paper_robot(), *DROP, intervals=23)  # limits, least violation
    assert result.status == 'infeasible'
    after = transcription.build_solver.cache_info()
    assert after.misses == before.misses and after.hits > before.hits


def test_counterweight_bounds_and_their_sensitivities():
    start, goal, tf = PAPER_PATHS['path2'][:3]
    capped = solve_coarse(replace(FREE, counterweight_max=1.0), start, goal, tf)
    assert capped.status == 'success', capped.message
    assert_allclose(capped.mc, 1.0)              # the paper's masses are all above 1 kg
    assert np.all(-capped.mu[:, -1] < -1e-3)      # KKT at the upper bound: dJ/dmc < 0
    zero = solve_coarse(replace(FREE, counterweight_max=0.0), start, goal, tf)
    fixed = solve_coarse(FREE, start, goal, tf, mc_fixed=np.zeros(3))
    assert zero.status == 'success' and np.all(zero.mc == 0.0)
    assert_allclose(zero.objective, fixed.objective, rtol=1e-6)


@pytest.mark.parametrize('case', ['square slow balanced', 'square slow fixed',
                                  'hexagon near the top', 'paper 30 s balanced'])
def test_slow_moves_and_the_top_of_the_workspace_converge_within_the_limits(case):
    """Issue 9: tf up to 30 s and z near the anchors, n = 3, 4, 6, with the default limits."""
    robot, start, goal, tf, mode = {
        'square slow balanced': (SQUARE, (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 30.0, 'balanced'),
        'square slow fixed': (SQUARE, (0.6, 0.6, 1.4), (-0.5, -0.2, 0.4), 12.0, 'fixed'),
        'hexagon near the top': (HEXAGON, (-0.3, 0.2, 1.5), (0.4, -0.3, 1.45), 3.0, 'fixed'),
        'paper 30 s balanced': (paper_robot(), (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 30.0,
                                'balanced'),
    }[case]
    n = robot.n_cables
    result = solve_coarse(robot, start, goal, tf,
                          mc_fixed=np.zeros(n) if mode == 'fixed' else None)
    assert result.status == 'success', result.message
    assert np.min(tensions(result, robot)) >= -1e-6
    assert np.min(result.X[2]) >= -1e-9 and np.max(result.X[2]) < 1.6
    for k in range(0, 31, 10):
        X, V, A = result.X[:, k], result.X_dot[:, k], result.X_ddot[:, k]
        M_t, N_t, G_t, J = ref.matrices(X, V, result.mc, robot)
        # IPOPT's tolerance, 1e-6 of r m g = 0.88 N m
        assert_allclose(-J.T @ result.tau[:, k], M_t @ A + N_t + G_t, atol=1e-5)


def test_a_given_guess_is_refined_in_its_own_basin():
    """
    A slow balanced task with many local minima in the masses (J from 0.001 to 0.09).

    A finer mesh started from the best coarse solution stays in its basin.
    """
    task = ((0.0574, 0.0407, 1.2467), (0.476, -0.3475, 1.2867), 3.0888)
    best = solve_coarse_multistart(FREE, *task)
    single = solve_coarse(FREE, *task)
    assert best.objective < 0.1 * single.objective             # the starts matter here
    fine = solve_coarse(FREE, *task, guess=best, intervals=60)
    assert fine.status == 'success' and fine.attempts[0] == 'guess: Solve_Succeeded'
    assert fine.objective < 1.0 * best.objective                # O(h^2): lower, same basin
    assert_allclose(fine.mc, best.mc, atol=0.3)
