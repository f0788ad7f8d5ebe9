"""
The direct-method oracle with physical limits (`direct_reference.py`), tested on its own.

The oracle is what the constrained indirect solver is checked against, so these tests check
the oracle against things it does not compute itself: the converged unconstrained optima of
its module docstring, the independent NumPy model of `numpy_model.py` (forward dynamics and
eq. 15 at the oracle's dense samples), the monotonicity of the optimum in the limits, its
refinement in N, and the closed-form fastest vertical drop with slack-free cables.
"""

from types import SimpleNamespace

import direct_reference as ref
import numpy as np
import numpy_model
import pytest

P = ref.paper_anchors()
ROBOT = ref.PAPER_ROBOT
PATH1 = ref.PAPER_PATHS[1]
FIXED = np.zeros(3)
J_PATH1 = 0.6158257598  # converged unconstrained optimum, fixed mc = 0 (module docstring)
# A slow move whose unconstrained optimum dives to z = -0.44 m (from a seeded search:
# numpy.random.default_rng(5), task 4): with the floor at z = 0 it must stay above.
FLOOR_TASK = ((-0.1988, 0.2374, 0.4542), (-0.0657, 0.1062, 0.4853), 5.1125)
FOUR = np.array([[1.0, 1.0, 1.6], [-1.0, 1.0, 1.6], [-1.0, -1.0, 1.6], [1.0, -1.0, 1.6]])


def path1(**kwargs):
    """Solve the paper's Path 1 (fixed mc = 0 unless counterweights is given)."""
    kwargs.setdefault('counterweights', FIXED)
    return ref.solve_direct(P, **ROBOT, start=PATH1['start'], goal=PATH1['goal'],
                            final_time=PATH1['final_time'], **kwargs)


@pytest.fixture(scope='module')
def unconstrained():
    return path1()


@pytest.fixture(scope='module')
def tension0():
    return path1(min_tension=0.0)


@pytest.fixture(scope='module')
def tension5():
    return path1(min_tension=5.0)


@pytest.fixture(scope='module')
def torque90(unconstrained):
    limit = 0.9 * np.abs(unconstrained.dense['tau']).max()
    return limit, path1(max_torque=limit)


@pytest.fixture(scope='module')
def floor():
    start, goal, tf = FLOOR_TASK
    free = ref.solve_direct(P, **ROBOT, start=start, goal=goal, final_time=tf,
                            counterweights=FIXED)
    limited = ref.solve_direct(P, **ROBOT, start=start, goal=goal, final_time=tf,
                               counterweights=FIXED, min_height=0.0)
    return free, limited


@pytest.fixture(scope='module')
def four_cable():
    """Balanced Path 1 on four cables: the minimum-norm torques slacken a cable."""
    args = {'start': PATH1['start'], 'goal': PATH1['goal'],
            'final_time': PATH1['final_time'], 'counterweights': None}
    free = ref.solve_direct(FOUR, **ROBOT, **args)
    limited = ref.solve_direct(FOUR, **ROBOT, **args, min_tension=0.0)
    return free, limited


def numpy_robot(anchors=P):
    """Return the robot as the plain namespace `numpy_model` reads (no planner package)."""
    return SimpleNamespace(P=np.asarray(anchors), mass=ROBOT['mass'],
                           pulley_radius=ROBOT['radius'], pulley_inertia=ROBOT['inertia'],
                           damping=ROBOT['damping'], gravity=ROBOT['gravity'])


def test_limits_off_is_the_unconstrained_optimum(unconstrained):
    assert unconstrained.success, unconstrained.message
    assert abs(unconstrained.objective / J_PATH1 - 1.0) < 1e-8
    assert max(unconstrained.violation.values()) == 0.0
    # the unconstrained optimum slackens cable 2 near t = 0 (paper Path 1, issue 8)
    T = unconstrained.dense['T']
    assert np.argmin(T.min(axis=1)) == 1 and -0.11 < T.min() < -0.09


def test_an_inactive_limit_changes_nothing(unconstrained):
    """The constrained NLP (tension rows, torque bounds) with slack limits: same optimum."""
    sol = path1(min_tension=-5.0, max_tension=200.0, max_torque=10.0)
    assert sol.success, sol.message
    assert abs(sol.objective / unconstrained.objective - 1.0) < 1e-9
    np.testing.assert_allclose(sol.tau, unconstrained.tau, atol=1e-5)


def test_min_tension_0_keeps_every_cable_taut(unconstrained, tension0):
    assert tension0.success, tension0.message
    assert tension0.dense['T'].min() >= -1e-6
    assert tension0.violation['min_tension'] == 0.0
    assert tension0.objective > unconstrained.objective
    # a small fix of a small defect: the optimum moves by ~1e-7 relative only
    assert tension0.objective < unconstrained.objective * (1.0 + 1e-5)


def test_min_tension_5(unconstrained, tension0, tension5):
    assert tension5.success, tension5.message
    assert tension5.dense['T'].min() >= 5.0 - 1e-6
    # the limit is active: cable 2 touches 5 N (up to the tightening, ~3e-3 N at N = 60)
    assert tension5.dense['T'][1].min() < 5.0 + 1e-2
    assert tension5.objective > tension0.objective * (1.0 + 1e-4)
    assert tension5.objective > unconstrained.objective * (1.0 + 1e-3)


def test_max_torque_at_90_percent_of_the_peak(unconstrained, torque90):
    limit, sol = torque90
    assert sol.success, sol.message
    assert np.abs(sol.dense['tau']).max() <= limit + 1e-9
    assert np.mean(np.abs(sol.dense['tau']) > limit - 1e-6) > 0.01
    assert sol.objective > unconstrained.objective * (1.0 + 1e-4)


def test_floor_keeps_a_diving_slow_move_above_it(floor):
    free, limited = floor
    assert free.success and limited.success, (free.message, limited.message)
    assert free.dense['X'][2].min() < -0.4
    assert limited.dense['X'][2].min() >= -1e-6
    assert limited.objective > free.objective * (1.0 + 1e-3)


def test_balanced_mode_with_limits_keeps_the_mass_bounds():
    sol = path1(counterweights=None, mc_lower=0.0, mc_upper=2.0, min_tension=5.0)
    assert sol.success, sol.message
    assert np.all(sol.counterweights >= 0.0) and np.all(sol.counterweights <= 2.0)
    assert sol.counterweights.max() == pytest.approx(2.0, abs=1e-6)  # the paper's 2.096 kg
    assert sol.dense['T'].min() >= 5.0 - 1e-6
    free = path1(counterweights=None, mc_lower=0.0, mc_upper=2.0)
    assert sol.objective >= free.objective


def test_four_cables_with_min_tension_0(four_cable):
    free, limited = four_cable
    assert free.success and limited.success, (free.message, limited.message)
    assert free.dense['T'].min() < -0.5
    assert limited.dense['T'].min() >= -1e-6
    assert limited.objective > free.objective
    assert np.all(limited.counterweights >= 0.0)


@pytest.mark.parametrize('name', ['tension5', 'torque90', 'floor', 'four_cable'])
def test_dense_samples_obey_the_independent_numpy_model(name, request):
    """The dense motion obeys the NumPy model: forward dynamics, eq. (15), eq. (18)."""
    sol = request.getfixturevalue(name)
    sol = sol[1] if isinstance(sol, tuple) else sol
    dense = sol.dense
    anchors = FOUR if name == 'four_cable' else P
    robot = numpy_robot(anchors)
    for k in np.linspace(0, dense['t'].size - 1, 25).astype(int):
        X, V, A, tau = (dense[key][:, k] for key in ('X', 'X_dot', 'X_ddot', 'tau'))
        np.testing.assert_allclose(
            A, numpy_model.forward_dynamics(X, V, tau, sol.counterweights, robot),
            rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(
            dense['T'][:, k], numpy_model.tensions(X, V, A, tau, sol.counterweights, robot),
            rtol=1e-9, atol=1e-8)
        # the cables' pull is what accelerates the end effector: m (X_ddot + g e_z) = -J^T T
        _, J = numpy_model.lengths_jacobian(X, anchors)
        force = ROBOT['mass'] * (A + np.array([0.0, 0.0, ROBOT['gravity']]))
        np.testing.assert_allclose(force, -J.T @ dense['T'][:, k], atol=1e-8)
    residual = ref.inverse_dynamics_residual(anchors, **ROBOT,
                                             counterweights=sol.counterweights,
                                             X=dense['X'], X_dot=dense['X_dot'],
                                             X_ddot=dense['X_ddot'], tau=dense['tau'])
    assert np.abs(residual).max() < 1e-10
    # the dense motion is the re-integration of the returned torques: it ends at rest at goal
    assert sol.defect < 1e-8


def test_refinement_in_n(tension5):
    """Halving the intervals moves the constrained optimum by far less than 1e-4."""
    fine = path1(min_tension=5.0, n_intervals=120)
    assert fine.success, fine.message
    assert abs(tension5.objective / fine.objective - 1.0) < 1e-5
    # both are feasible motions of the continuous problem, so neither is far below it
    assert fine.objective <= tension5.objective


def test_tensions_helper_is_eq15(tension5):
    dense = tension5.dense
    T = ref.tensions(P, **ROBOT, counterweights=FIXED, X=dense['X'], X_dot=dense['X_dot'],
                     X_ddot=dense['X_ddot'], tau=dense['tau'])
    np.testing.assert_allclose(T, dense['T'], atol=1e-10)


def test_fastest_vertical_drop_is_free_fall():
    """
    Cables that only pull cannot accelerate the end effector down faster than g.

    On the vertical through the centre every cable pulls upwards, so with T >= 0 the
    height obeys z_ddot >= -g: a rest-to-rest drop by d takes at least sqrt(2 d / g), and
    any longer time is feasible (fall, then brake hard). The discrete control needs one or
    two intervals to brake, so the direct answer lies a little above the bound.
    """
    start, goal = (0.0, 0.0, 1.2), (0.0, 0.0, 0.4)
    bound = np.sqrt(2.0 * 0.8 / ROBOT['gravity'])
    res = ref.direct_fastest_time(P, **ROBOT, start=start, goal=goal, counterweights=FIXED,
                                  min_tension=0.0, tf_guess=0.5, tol=1e-3)
    assert res.success, res.trials
    assert res.time - res.lower <= 1e-3
    assert bound <= res.lower and res.time <= bound + 5e-3
    sol = res.solution
    assert sol.dense['T'].min() >= -1e-6
    assert sol.t[-1] == pytest.approx(res.time)
    # monotone: feasible 5 ms slower; the bracket's lower end (< 1 ms faster) is infeasible
    assert (res.lower, False) in res.trials
    slow = ref.solve_direct(P, **ROBOT, start=start, goal=goal, final_time=res.time + 5e-3,
                            initial_guess=sol, counterweights=FIXED, min_tension=0.0,
                            tol=1e-8, max_iter=500)
    assert slow.success and max(slow.violation.values()) < 1e-7


@pytest.mark.slow
def test_fastest_torque_limited_move_is_monotone():
    """
    Path 2 with 1.5 N m motors: feasible 5 ms above the direct answer, infeasible 5 ms below.

    0.5948 s is `direct_fastest_time` at N = 60 (bracket [0.5943, 0.5948] s); the
    unconstrained Path 2 needs 1.21 N m in its 1 s.
    """
    path = ref.PAPER_PATHS[2]
    args = {'start': path['start'], 'goal': path['goal'], 'counterweights': FIXED,
            'min_tension': 0.0, 'max_torque': 1.5, 'tol': 1e-8, 'max_iter': 200}
    slow = ref.solve_direct(P, **ROBOT, final_time=0.5948 + 5e-3, **args)
    assert slow.success and max(slow.violation.values()) < 1e-7, slow.message
    assert np.abs(slow.dense['tau']).max() <= 1.5 + 1e-9
    fast = ref.solve_direct(P, **ROBOT, final_time=0.5948 - 5e-3, initial_guess=slow, **args)
    assert not (fast.success and max(fast.violation.values()) < 1e-7), fast.message
