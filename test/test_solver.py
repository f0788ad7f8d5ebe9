"""
The indirect solver on the paper's paths and beyond: results, optimality, consistency.

References are independent of the code under test: the paper's Tables 3-4 and 6-7, the
NumPy model of `numpy_model.py`, finite differences of the objective, and the constancy of
the Hamiltonian along an optimal motion of this autonomous problem.
"""

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.model.robot import paper_robot
import numpy as np
from numpy.testing import assert_allclose
import numpy_model as ref
import pytest

# The paper's problem: every limit off (limits: test_limits.py).
UNLIMITED = paper_robot().without_limits()

# (start, goal, tf, unbalanced J, balanced J, counterweights), paper Tables 2-7.
PAPER_PATHS = {
    'path1': ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, 0.6186, 0.1600,
              (0.9420, 0.0908, 2.0961)),
    'path2': ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0, 1.5445, 0.1691,
              (1.7632, 2.8214, 2.4851)),
}
FAST_MOVE = ((0.3, 0.0, 0.8), (-0.3, 0.0, 0.8), 0.4)


@pytest.fixture(scope='module')
def paper_results():
    return {name: plan(*path[:3], robot=UNLIMITED) for name, path in PAPER_PATHS.items()}


@pytest.mark.parametrize('name', PAPER_PATHS)
def test_paper_tables(paper_results, name):
    *_, J_unbalanced, J_balanced, mc = PAPER_PATHS[name]
    result = paper_results[name]
    assert result.success, result.message
    assert_allclose(result.counterweights, mc, atol=1e-3)
    assert abs(result.objective / J_balanced - 1.0) < 0.01
    assert abs(result.objective_unbalanced / J_unbalanced - 1.0) < 0.01
    assert result.active_bounds == []


def test_paper_path1_tensions(paper_results):
    """Unconstrained, the unbalanced Path 1 slackens cable 2 near t = 0; the balanced one not."""
    balanced = paper_results['path1']
    assert balanced.tension_feasible
    assert np.min(balanced.min_tension) > 3.0
    unbalanced = plan(*PAPER_PATHS['path1'][:3], mode='fixed', compare=False, robot=UNLIMITED)
    assert np.argmin(unbalanced.min_tension) == 1
    assert -0.2 < np.min(unbalanced.min_tension) < 0.0
    assert unbalanced.min_tension_time[1] < 0.05
    # the reported minimum is the minimum of a dense independent sampling
    dense = unbalanced.sample(4001)
    assert_allclose(np.min(dense.T, axis=1), unbalanced.min_tension, atol=1e-6)


@pytest.mark.parametrize('name', PAPER_PATHS)
def test_boundary_conditions_and_sensitivities(paper_results, name):
    start, goal, tf = PAPER_PATHS[name][:3]
    result = paper_results[name]
    y0, yf = result.state([0.0, tf]).T
    assert_allclose(y0[0:3], start, atol=1e-10)
    assert_allclose(yf[0:3], goal, atol=1e-10)
    assert_allclose(y0[3:6], 0.0, atol=1e-10)
    assert_allclose(yf[3:6], 0.0, atol=1e-10)
    assert_allclose(y0[12:], 0.0, atol=1e-10)
    assert_allclose(yf[12:], 0.0, atol=1e-10)    # mu(tf) = 0: J stationary in mc
    tr = result.sample(51)
    assert tr.t[0] == 0.0 and tr.t[-1] == tf
    assert_allclose(np.diff(tr.t), tf / 50, rtol=1e-12)


@pytest.mark.parametrize('name', PAPER_PATHS)
def test_hamiltonian_is_constant(paper_results, name):
    """The problem is autonomous, so H is constant along the optimal motion."""
    result = paper_results[name]
    t = np.linspace(0.0, result.final_time, 201)
    y = result.state(t)
    system = result._system
    H, _ = system.hamiltonian(y, system.torques(y, result.counterweights),
                              result.counterweights)
    scale = np.max(np.abs(H)) + np.max(np.sum(system.torques(y, result.counterweights) ** 2,
                                              axis=0))
    assert np.ptp(H) < 1e-3 * scale


@pytest.mark.parametrize('name', PAPER_PATHS)
def test_torques_are_inverse_dynamics_of_the_motion(paper_results, name):
    """Sampled torques reproduce the sampled motion through the NumPy model (eq. 18)."""
    result = paper_results[name]
    robot = result.robot
    tr = result.sample(2001)
    dt = tr.t[1] - tr.t[0]
    A_fd = np.gradient(tr.X_dot, dt, axis=1, edge_order=2)
    scale = np.max(np.abs(tr.X_ddot))
    assert np.max(np.abs(A_fd - tr.X_ddot)[:, 2:-2]) < 1e-3 * scale
    G = np.array([0.0, 0.0, robot.mass * robot.gravity])
    for k in range(0, 2001, 50):
        X, V, A = tr.X[:, k], tr.X_dot[:, k], tr.X_ddot[:, k]
        M_t, N_t, G_t, J = ref.matrices(X, V, result.counterweights, robot)
        assert_allclose(-J.T @ tr.tau[:, k], M_t @ A + N_t + G_t, rtol=1e-9, atol=1e-10)
        # and the tensions balance the end effector, eq. (10)
        assert_allclose(-J.T @ tr.T[:, k], robot.mass * A + G, rtol=1e-9, atol=1e-9)
    # the objective is the integral of the squared torques (eq. 32)
    J_samples = np.trapezoid(np.sum(tr.tau ** 2, axis=0), tr.t)
    assert abs(J_samples / result.objective - 1.0) < 1e-5


def test_fixed_mode_at_the_optimum_reproduces_the_balanced_objective(paper_results):
    balanced = paper_results['path1']
    fixed = plan(*PAPER_PATHS['path1'][:3], mode='fixed',
                 counterweights=balanced.counterweights, compare=False, robot=UNLIMITED)
    assert fixed.success
    assert abs(fixed.objective / balanced.objective - 1.0) < 1e-6
    assert_allclose(fixed.dJ_dmc, 0.0, atol=1e-5)


def test_sensitivity_mu_matches_finite_differences_of_the_objective():
    """In fixed mode, -mu(tf) = dJ/dmc (eq. 36): check against re-solving at mc +- h."""
    start, goal, tf = PAPER_PATHS['path2'][:3]
    mc = np.array([0.5, 1.0, 1.5])
    base = plan(start, goal, tf, mode='fixed', counterweights=mc, compare=False, tol=1e-6,
                robot=UNLIMITED)
    h = 1e-3
    for i in range(3):
        e = np.eye(3)[i] * h
        up = plan(start, goal, tf, mode='fixed', counterweights=mc + e, compare=False,
                  tol=1e-6, robot=UNLIMITED)
        down = plan(start, goal, tf, mode='fixed', counterweights=mc - e, compare=False,
                    tol=1e-6, robot=UNLIMITED)
        fd = (up.objective - down.objective) / (2 * h)
        assert abs(base.dJ_dmc[i] - fd) < 1e-4 * max(1.0, abs(fd))


def test_balanced_optimum_is_a_local_minimum_in_the_masses(paper_results):
    balanced = paper_results['path2']
    start, goal, tf = PAPER_PATHS['path2'][:3]
    rng = np.random.default_rng(11)
    for _ in range(3):
        mc = balanced.counterweights + rng.normal(scale=0.05, size=3)
        other = plan(start, goal, tf, mode='fixed', counterweights=mc, compare=False,
                     robot=UNLIMITED)
        assert other.objective > balanced.objective


def test_fast_motion_holds_a_counterweight_at_zero_with_kkt():
    result = plan(*FAST_MOVE, robot=UNLIMITED)
    assert result.success, result.message
    assert result.active_bounds, 'the unconstrained optimum has a negative mass here'
    assert np.all(result.counterweights >= 0.0)
    for i in range(3):
        if i in result.active_bounds:
            assert result.counterweights[i] == 0.0
            assert result.dJ_dmc[i] >= -1e-6       # J does not decrease into mc_i > 0
        else:
            assert abs(result.dJ_dmc[i]) < 1e-6
    # releasing the bound inwards only costs
    for i in result.active_bounds:
        mc = result.counterweights + 0.02 * np.eye(3)[i]
        other = plan(*FAST_MOVE, mode='fixed', counterweights=mc, compare=False,
                     robot=UNLIMITED)
        assert other.objective >= result.objective


def test_upper_counterweight_bound():
    robot = RobotParameters(counterweight_max=2.0)
    start, goal, tf = PAPER_PATHS['path2'][:3]
    result = plan(start, goal, tf, robot=robot)
    assert result.success, result.message
    assert np.all(result.counterweights <= 2.0 + 1e-12)
    assert 1 in result.active_bounds and 2 in result.active_bounds
    assert result.counterweights[1] == 2.0
    for i in result.active_bounds:
        assert result.dJ_dmc[i] <= 1e-6           # J would decrease above the bound


def test_four_cable_robot_plans_minimum_norm_torques():
    robot = RobotParameters(anchors=((-1.0, -1.0, 1.6), (1.1, -0.9, 1.5), (1.0, 1.0, 1.7),
                                     (-0.9, 1.1, 1.5)), mass=2.5).without_limits()
    result = plan((0.3, -0.2, 0.9), (-0.2, 0.3, 0.5), 1.2, robot=robot)
    assert result.success, result.message
    assert result.counterweights.shape == (4,)
    tr = result.sample(21)
    for k in range(21):
        _, J = ref.lengths_jacobian(tr.X[:, k], robot.P)
        projector = J @ np.linalg.solve(J.T @ J, J.T)
        assert_allclose(projector @ tr.tau[:, k], tr.tau[:, k], atol=1e-12)


def test_time_budget_ends_a_solve_with_a_status():
    result = plan(*PAPER_PATHS['path1'][:3], time_budget=1e-4, robot=UNLIMITED)
    assert not result.success
    assert result.status == 'time_budget'
    assert 'time budget' in result.message
    assert np.isnan(result.objective)
    with pytest.raises(RuntimeError, match='no trajectory'):
        result.sample(5)


def test_max_nodes_failure_is_a_status_not_an_exception():
    result = plan(*PAPER_PATHS['path1'][:3], max_nodes=12, initial_nodes=11, tol=1e-9,
                  robot=UNLIMITED)
    assert not result.success
    assert result.status == 'max_nodes'


def test_start_equal_to_goal_beats_holding_still():
    """Holding still is feasible, so the optimum of a zero-length move costs no more."""
    robot = paper_robot()
    X0 = np.array([0.1, 0.1, 0.8])
    result = plan(X0, X0, 1.0, mode='fixed', compare=False, robot=UNLIMITED)
    assert result.success
    tr = result.sample(11)
    assert_allclose(tr.X[:, [0, -1]], np.column_stack([X0, X0]), atol=1e-10)
    M_t, N_t, G_t, J = ref.matrices(X0, np.zeros(3), np.zeros(3), robot)
    tau_static = np.linalg.solve(-J.T, G_t)
    J_static = 1.0 * tau_static @ tau_static
    assert result.objective <= J_static
    assert result.objective > 0.5 * J_static


BAD_REQUESTS = [
    ({'start': (0.5, -0.3, 1.6)},
     r'start \(0.5, -0.3, 1.6\) is outside the workspace: '
     r'z = 1.6 m must be below the lowest anchor height 1.5 m'),
    ({'goal': (3.0, 0.0, 0.5)},
     r'goal \(3, 0, 0.5\) is outside the workspace: \(x, y\) '
     r"must lie inside the anchors' horizontal hull"),
    ({'start': (0.5, float('nan'), 1.0)}, r'start must be finite, got \(0.5, nan, 1\)'),
    ({'goal': (0.1, 0.2)}, r'goal must be three numbers \[x, y, z\], got shape \(2,\)'),
    ({'goal': 'here'}, r'goal must be three numbers \[x, y, z\]'),
    ({'final_time': 0.0}, r'final_time must be finite and > 0 s, got 0'),
    ({'final_time': -1.0}, r'final_time must be finite and > 0 s, got -1'),
    ({'final_time': float('inf')}, r'final_time must be finite and > 0 s, got inf'),
    ({'final_time': 'soon'}, r"final_time must be a number of seconds, got 'soon'"),
    ({'mode': 'optimal'}, r"mode must be 'balanced' or 'fixed', got 'optimal'"),
    ({'counterweights': (1.0, 1.0, 1.0)}, r"counterweights are given only in mode 'fixed'"),
    ({'mode': 'fixed', 'counterweights': (1.0, 1.0)},
     r'counterweights must be 3 numbers \(kg\), one per cable, got shape \(2,\)'),
    ({'mode': 'fixed', 'counterweights': (1.0, -1.0, 1.0)},
     r'counterweights must be finite and >= 0 kg, got \[1.0, -1.0, 1.0\]'),
    ({'tolerance': 1e-3}, r'unknown solver option\(s\): tolerance'),
    ({'tol': -1.0}, r'tol must be finite and > 0, got -1.0'),
    ({'max_nodes': 2.5}, r'max_nodes must be an integer >= 10, got 2.5'),
]


@pytest.mark.parametrize('kwargs, message', BAD_REQUESTS)
def test_bad_requests_raise_value_error(kwargs, message):
    args = {'start': (0.5, -0.3, 1.1), 'goal': (-0.1, 0.45, 0.3), 'final_time': 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=f'^{message}'):
        plan(args.pop('start'), args.pop('goal'), args.pop('final_time'), **args)
