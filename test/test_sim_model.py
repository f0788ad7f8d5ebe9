"""
The MuJoCo robot against the paper's model: statics, a free swing, inverse dynamics.

The simulator's physics is MuJoCo's (cable_balance_planner.sim shares no code with the
planner's model). The references here are the paper's model, eqs. (1)-(18): the
independent NumPy statement in numpy_model.py, the scipy integration of its eq. (18), and
the planner's own trajectories (torques eq. 27 and tensions eq. 15 of a plan).
"""

import subprocess
import sys

from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import RobotParameters
from cable_balance_planner.sim import build_mjcf, CableRobotSim, MotorDriver
import numpy as np
from numpy.testing import assert_allclose
import numpy_model
import pytest
from scipy.integrate import solve_ivp

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
SQUARE = RobotParameters(anchors=((-1.0, -1.0, 1.5), (1.0, -1.0, 1.6), (1.0, 1.0, 1.4),
                                  (-1.0, 1.0, 1.5)))
ROBOTS = {'paper': RobotParameters(), 'square': SQUARE}


def random_positions(robot, rng, count):
    """Return `count` reachable positions, shape (count, 3), away from the hull's edges."""
    points = []
    while len(points) < count:
        X = rng.uniform([-0.5, -0.4, 0.2], [0.5, 0.5, 1.1])
        try:
            robot.check_position(X)
        except ValueError:
            continue
        points.append(X)
    return np.array(points)


def static_torques(X, mc, robot):
    """Return the least-norm torques holding the robot at rest at X (eq. 18, zero rates)."""
    _, _, G_t, J = numpy_model.matrices(X, np.zeros(3), mc, robot)
    return -J @ np.linalg.solve(J.T @ J, G_t)


@pytest.mark.parametrize('name', ROBOTS)
def test_static_tensions_match_the_papers_model(name):
    """Held at rest at five positions, the measured tensions are eq. (15)'s within 1e-3."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(19)
    n = robot.n_cables
    worst = 0.0
    for X in random_positions(robot, rng, 5):
        mc = rng.uniform(0.0, 2.0, n) * (rng.random(n) < 0.7)   # some zero counterweights
        tau = static_torques(X, mc, robot)
        T_ref = numpy_model.tensions(X, np.zeros(3), np.zeros(3), tau, mc, robot)
        assert np.all(T_ref > 1.0)
        sim = CableRobotSim(robot, mc)
        sim.set_state(X)
        driver = MotorDriver(n, sim.pulley_angles, tau)
        for _ in range(200):
            T = sim.step(driver.torque(sim.time, sim.pulley_angles, sim.pulley_rates))
        worst = max(worst, float(np.max(np.abs(T / T_ref - 1.0))))
        assert np.linalg.norm(sim.position - X) < 1e-6
    assert worst < 1e-3, f'static tensions {worst:.2e} relative from eq. (15)'


def test_free_swing_follows_the_papers_equation_of_motion():
    """
    Constant torques, a start velocity, no feedback: 1 s of motion is eq. (18)'s.

    The torques hold the start at rest; the counterweights are Path 1's balanced ones; the
    robot swings 4-9 cm. The reference integrates eq. (18) with scipy (DOP853, tight
    tolerances). Tensions are compared after 10 ms: MuJoCo's constraints leave the
    J_dot X_dot term out of the constraint acceleration and catch it by stabilisation
    within a few time constants, so a start in motion begins ~0.3 N off.
    """
    robot = RobotParameters()
    mc = np.array([0.9, 0.1, 2.1])
    X0, V0 = np.array([0.1, 0.0, 0.7]), np.array([0.4, -0.3, 0.2])
    tau = static_torques(X0, mc, robot)

    def rhs(_, y):
        return np.concatenate([y[3:], numpy_model.forward_dynamics(y[:3], y[3:], tau, mc,
                                                                   robot)])

    t = np.arange(1001) * 1e-3
    ref = solve_ivp(rhs, (0.0, 1.0), np.concatenate([X0, V0]), t_eval=t, method='DOP853',
                    rtol=1e-11, atol=1e-12)
    sim = CableRobotSim(robot, mc)
    sim.set_state(X0, V0, time=0.0)
    X, T = np.empty((3, t.size)), np.empty((3, t.size))
    for k in range(t.size):
        X[:, k] = sim.position
        T[:, k] = sim.step(tau)
    T_ref = np.array([numpy_model.tensions(ref.y[:3, k], ref.y[3:, k], rhs(0, ref.y[:, k])[3:],
                                           tau, mc, robot) for k in range(t.size)]).T
    assert np.ptp(ref.y[:3], axis=1).min() > 0.04              # it really swings
    assert np.max(np.linalg.norm(X - ref.y[:3], axis=0)) < 5e-6
    late = t >= 0.01
    assert np.max(np.abs(T[:, late] / T_ref[:, late] - 1.0)) < 1e-3


@pytest.mark.parametrize('name', ROBOTS)
def test_inverse_dynamics_at_random_states(name):
    """Inverse dynamics from MuJoCo: eq. (18)'s least-norm torques and eq. (15)'s T."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(7)
    n = robot.n_cables
    mc = np.array([0.5, 0.0, 1.2, 0.3][:n])
    sim = CableRobotSim(robot, mc)
    for X in random_positions(robot, rng, 4):
        V, A = rng.normal(scale=0.5, size=3), rng.normal(scale=2.0, size=3)
        M_t, N_t, G_t, J = numpy_model.matrices(X, V, mc, robot)
        tau_ref = -J @ np.linalg.solve(J.T @ J, M_t @ A + N_t + G_t)
        tau, T = sim.inverse_dynamics(X, V, A)
        assert_allclose(tau, tau_ref, rtol=1e-7, atol=1e-9)
        assert_allclose(T, numpy_model.tensions(X, V, A, tau_ref, mc, robot), rtol=1e-7)


@pytest.fixture(scope='module')
def balanced_path1():
    result = plan(*PATH1, compare=False)
    assert result.success, result.message
    return result


def test_inverse_dynamics_of_a_planned_motion(balanced_path1):
    """Along balanced Path 1, MuJoCo needs the planned torques and sees the planned T."""
    result = balanced_path1
    tr = result.sample(41)
    sim = CableRobotSim(result.robot, result.counterweights)
    for k in range(tr.t.size):
        tau, T = sim.inverse_dynamics(tr.X[:, k], tr.X_dot[:, k], tr.X_ddot[:, k])
        assert_allclose(tau, tr.tau[:, k], rtol=1e-6, atol=1e-8)
        assert_allclose(T, tr.T[:, k], rtol=1e-6)


def test_holding_torques_are_the_statics():
    robot = RobotParameters()
    mc = np.array([0.9, 0.0, 2.0])
    X = np.array([0.1, -0.05, 0.6])
    sim = CableRobotSim(robot, mc)
    assert_allclose(sim.holding_torques(X), static_torques(X, mc, robot), rtol=1e-9)


def test_a_cable_only_pulls():
    """Unwinding a pulley leaves its cable slack at zero tension; the others carry m g."""
    robot = RobotParameters()
    sim = CableRobotSim(robot)
    X = np.array([0.0, 0.0, 0.8])
    tau = static_torques(X, np.zeros(3), robot)
    sim.set_state(X)
    sim.data.qpos[sim.model.joint('pulley_1').qposadr[0]] -= 0.01   # 0.3 mm of slack
    sim.data.qpos[sim.model.joint('counterweight_1').qposadr[0]] += 0.01 * 0.03
    T = sim.step(tau)
    assert T[0] == 0.0 and sim.slack(T).tolist() == [True, False, False]
    assert np.all(T[1:] > 1.0)


@pytest.mark.parametrize('n', [3, 5, 8])
def test_any_number_of_cables_gives_a_model(n):
    angles = 2.0 * np.pi * np.arange(n) / n
    robot = RobotParameters(anchors=[(np.cos(a), np.sin(a), 1.5) for a in angles])
    xml = build_mjcf(robot, np.full(n, 0.2))
    assert xml.count('<spatial ') == n and xml.count('type="hinge"') == n
    sim = CableRobotSim(robot, np.full(n, 0.2))
    assert sim.model.nu == n and sim.model.ntendon == n


@pytest.mark.parametrize('counterweights, match', [
    ([1.0, 2.0], 'counterweights must be 3'),
    ([1.0, -2.0, 0.0], 'finite masses >= 0'),
    ([1.0, float('nan'), 0.0], 'finite masses >= 0'),
])
def test_bad_counterweights_are_refused(counterweights, match):
    with pytest.raises(ValueError, match=match):
        build_mjcf(RobotParameters(), counterweights)


def test_the_simulator_imports_no_rclpy():
    code = ('import sys\n'
            'from cable_balance_planner import plan\n'
            'from cable_balance_planner.sim import simulate\n'
            'simulate(plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, compare=False))\n'
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py")]\n'
            'assert not bad, bad\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
