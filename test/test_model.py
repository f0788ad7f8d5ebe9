"""
The compiled CasADi model against an independent NumPy statement of eqs. (1)-(18).

Also: the exact Jacobians of the canonical system against central finite differences, the
Hamiltonian's stationarity in tau (eq. 27), and compiled against interpreted evaluation.
"""

from cable_balance_planner.core.indirect.pmp import _canonical_functions, CanonicalSystem
from cable_balance_planner.core.model import codegen
from cable_balance_planner.core.model.robot import paper_robot, RobotParameters
from cable_balance_planner.core.model.robot_model import RobotModel
import numpy as np
from numpy.testing import assert_allclose
import numpy_model as ref
import pytest

FOUR_CABLES = RobotParameters(anchors=((-1.0, -1.0, 1.6), (1.1, -0.9, 1.5),
                                       (1.0, 1.0, 1.7), (-0.9, 1.1, 1.5)), mass=2.5)
ROBOTS = {'paper': paper_robot(), 'four_cables': FOUR_CABLES}


def test_paper_anchors_eq1():
    b = np.sqrt(3.0)
    expected = [[-1.0, -b / 3, 1.5], [1.0, -b / 3, 1.5], [0.0, 2 * b / 3, 1.5]]
    assert_allclose(paper_robot().P, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize('name', ROBOTS)
def test_model_matches_numpy_reference(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(1)
    model = RobotModel(robot)
    n, m = robot.n_cables, 7
    X, V = ref.random_state(rng, robot, m)
    A = rng.normal(size=(3, m))
    tau = rng.normal(scale=0.3, size=(n, m))
    mc = rng.uniform(0.0, 3.0, size=n)
    L, L_dot, L_ddot, beta = model.kinematics(X, V, A)
    T = model.cable_tensions(X, V, A, tau, mc)
    X_ddot = model.forward_dynamics(X, V, tau, mc)
    for k in range(m):
        L_ref, J_ref = ref.lengths_jacobian(X[:, k], robot.P)
        assert_allclose(L[:, k], L_ref, rtol=1e-13)
        assert_allclose(L_dot[:, k], J_ref @ V[:, k], rtol=1e-12, atol=1e-14)
        assert_allclose(L_ddot[:, k], ref.jacobian_rate(X[:, k], V[:, k], robot.P) @ V[:, k]
                        + J_ref @ A[:, k], rtol=1e-12, atol=1e-13)
        assert_allclose(beta[:, k], (robot.L0 - L_ref) / robot.pulley_radius, rtol=1e-12)
        assert_allclose(T[:, k], ref.tensions(X[:, k], V[:, k], A[:, k], tau[:, k], mc, robot),
                        rtol=1e-12)
        assert_allclose(X_ddot[:, k], ref.forward_dynamics(X[:, k], V[:, k], tau[:, k], mc,
                                                           robot), rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize('name', ROBOTS)
def test_inverse_dynamics_inverts_forward_dynamics(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(2)
    model = RobotModel(robot)
    X, V = ref.random_state(rng, robot, 5)
    A = rng.normal(size=(3, 5))
    mc = rng.uniform(0.0, 3.0, size=robot.n_cables)
    tau = model.inverse_dynamics(X, V, A, mc)
    assert_allclose(model.forward_dynamics(X, V, tau, mc), A, rtol=1e-10, atol=1e-10)
    # minimum norm: tau lies in the range of J (for n = 3 trivially)
    for k in range(5):
        _, J = ref.lengths_jacobian(X[:, k], robot.P)
        projector = J @ np.linalg.solve(J.T @ J, J.T)
        assert_allclose(projector @ tau[:, k], tau[:, k], atol=1e-12)


def test_inverse_dynamics_mc_is_the_derivative():
    robot = paper_robot()
    rng = np.random.default_rng(3)
    model = RobotModel(robot)
    X, V = ref.random_state(rng, robot, 4)
    A = rng.normal(size=(3, 4))
    mc = np.array([0.5, 1.0, 2.0])
    D = model.inverse_dynamics_mc(X, V, A, mc)
    eps = 1e-6
    for i in range(3):
        e = np.eye(3)[i] * eps
        fd = (model.inverse_dynamics(X, V, A, mc + e)
              - model.inverse_dynamics(X, V, A, mc - e)) / (2 * eps)
        assert_allclose(D[:, i, :], fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize('name', ROBOTS)
def test_tensions_balance_the_end_effector(name):
    """Eq. (15) tensions satisfy the end effector's own equation -J^T T = m X_ddot + G."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(4)
    model = RobotModel(robot)
    X, V = ref.random_state(rng, robot, 6)
    tau = rng.normal(scale=0.3, size=(robot.n_cables, 6))
    mc = rng.uniform(0.0, 3.0, size=robot.n_cables)
    A = model.forward_dynamics(X, V, tau, mc)
    T = model.cable_tensions(X, V, A, tau, mc)
    G = np.array([0.0, 0.0, robot.mass * robot.gravity])
    for k in range(6):
        _, J = ref.lengths_jacobian(X[:, k], robot.P)
        assert_allclose(-J.T @ T[:, k], robot.mass * A[:, k] + G, rtol=1e-10, atol=1e-10)


def _costates(rng, robot, m):
    X, V = ref.random_state(rng, robot, m)
    rest = rng.normal(scale=0.1, size=(6 + robot.n_cables, m))
    return np.vstack([X, V, rest])


@pytest.mark.parametrize('name', ROBOTS)
def test_canonical_jacobians_match_finite_differences(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(5)
    system = CanonicalSystem(robot)
    y = _costates(rng, robot, 4)
    mc = rng.uniform(0.2, 3.0, size=robot.n_cables)
    df_dy, df_dmc = system.fun_jac(y, mc)
    eps = 1e-6
    fd_y = np.empty_like(df_dy)
    for i in range(system.n_y):
        e = np.zeros((system.n_y, 1))
        e[i] = eps
        fd_y[:, i, :] = (system.fun(y + e, mc) - system.fun(y - e, mc)) / (2 * eps)
    fd_mc = np.empty_like(df_dmc)
    for i in range(robot.n_cables):
        e = np.eye(robot.n_cables)[i] * eps
        fd_mc[:, i, :] = (system.fun(y, mc + e) - system.fun(y, mc - e)) / (2 * eps)
    scale = np.max(np.abs(df_dy))
    assert np.max(np.abs(df_dy - fd_y)) < 1e-7 * scale
    assert np.max(np.abs(df_dmc - fd_mc)) < 1e-7 * max(1.0, np.max(np.abs(df_dmc)))


@pytest.mark.parametrize('name', ROBOTS)
def test_control_law_minimises_the_hamiltonian(name):
    """H_tau = 0 at tau = 1/2 J M_t^{-1} psi_2 (eq. 27), and H grows away from it."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(6)
    system = CanonicalSystem(robot)
    y = _costates(rng, robot, 5)
    mc = rng.uniform(0.0, 3.0, size=robot.n_cables)
    tau = system.torques(y, mc)
    H, H_tau = system.hamiltonian(y, tau, mc)
    assert np.max(np.abs(H_tau)) < 1e-12
    for _ in range(3):
        dtau = rng.normal(scale=0.05, size=tau.shape)
        H_other, _ = system.hamiltonian(y, tau + dtau, mc)
        assert np.all(H_other > H)


@pytest.mark.parametrize('name', ROBOTS)
def test_costate_equations_are_minus_the_hamiltonian_gradient(name):
    """Check psi' = -dH/dx and mu' = -dH/dmc (eqs. 25-26), by finite differences of H itself."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(7)
    system = CanonicalSystem(robot)
    y = _costates(rng, robot, 3)
    mc = rng.uniform(0.0, 3.0, size=robot.n_cables)
    f = system.fun(y, mc)

    def H_star(y, mc):
        return system.hamiltonian(y, system.torques(y, mc), mc)[0][0]

    eps = 1e-6
    for i in range(6):
        e = np.zeros((system.n_y, 1))
        e[i] = eps
        dH = (H_star(y + e, mc) - H_star(y - e, mc)) / (2 * eps)
        assert_allclose(f[6 + i], -dH, rtol=1e-6, atol=1e-9)
    for i in range(robot.n_cables):
        e = np.eye(robot.n_cables)[i] * eps
        dH = (H_star(y, mc + e) - H_star(y, mc - e)) / (2 * eps)
        assert_allclose(f[12 + i], -dH, rtol=1e-6, atol=1e-9)
    # the state equations are the dynamics under the optimal torques
    tau = system.torques(y, mc)
    assert_allclose(f[0:3], y[3:6])
    for k in range(3):
        assert_allclose(f[3:6, k], ref.forward_dynamics(y[0:3, k], y[3:6, k], tau[:, k], mc,
                                                        robot), rtol=1e-10, atol=1e-12)


def test_compiled_and_interpreted_evaluation_agree(monkeypatch):
    if not codegen.jit_enabled():
        pytest.skip('compilation disabled by CABLE_BALANCE_PLANNER_JIT=0')
    monkeypatch.setenv('CABLE_BALANCE_PLANNER_JIT', '0')
    interpreted = _canonical_functions.__wrapped__(3)
    compiled = _canonical_functions(3)
    assert compiled['f_jac'].class_name() != interpreted['f_jac'].class_name()
    robot = paper_robot()
    rng = np.random.default_rng(8)
    y = _costates(rng, robot, 6)
    system = CanonicalSystem(robot)
    args = (y, np.array([[1.0], [0.5], [2.0]]), system.theta)
    for name in ('f', 'f_jac', 'tau'):
        for a, b in zip(compiled[name].call(list(args)), interpreted[name].call(list(args))):
            assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-14)


def test_compile_failure_falls_back_to_interpreted(monkeypatch, tmp_path, caplog):
    import casadi as ca

    x = ca.SX.sym('x')
    f = ca.Function('cbp_fallback_probe', [x], [x ** 2])
    monkeypatch.setenv('CC', str(tmp_path / 'no-such-compiler'))
    monkeypatch.setenv('CABLE_BALANCE_PLANNER_CACHE', str(tmp_path / 'cache'))
    out = codegen.compile_functions([f], 'cbp_probe')
    assert out['cbp_fallback_probe'] is f
    assert 'compiling the model failed' in caplog.text
