"""
Physical limits inside the optimal control: the constrained control law and its solutions.

The comparisons with the independent direct method (the floor among them) are in
test_limits_crosscheck.py; these tests check the pieces: the control law is the minimiser
of the augmented Hamiltonian, its Jacobians are exact, the limits hold on a dense
sampling, the sensitivity -mu(tf) is the derivative of re-solved objectives, and plans
without an active limit are exactly the unconstrained optimum.
"""

from concurrent.futures import ThreadPoolExecutor
import math
import time

from cable_balance_planner import plan, RobotParameters
from cable_balance_planner.core.indirect.barrier import relaxed_log
from cable_balance_planner.core.indirect.bvp import SolverOptions
from cable_balance_planner.core.indirect.exact import solve_exact
from cable_balance_planner.core.indirect.limits import ConstrainedSystem
from cable_balance_planner.core.model import codegen
from cable_balance_planner.core.model.ends import Ends
from cable_balance_planner.core.model.robot_model import RobotModel
from cable_balance_planner.core.report import to_json_dict
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import numpy_model
import pytest
from scipy.optimize import minimize

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
# Accuracy, not speed, is tested here (speed: benchmarks/bench_limits.py): a budget that a
# loaded machine cannot exhaust.
BUDGET = 30.0
UNLIMITED = RobotParameters().without_limits()


@pytest.fixture(scope='module')
def path1_unconstrained():
    return plan(*PATH1, mode='fixed', robot=UNLIMITED, compare=False, time_budget=BUDGET)


@pytest.fixture(scope='module')
def path1_min_tension_5():
    robot = RobotParameters(min_tension=5.0)
    return {mode: plan(*PATH1, mode=mode, robot=robot, time_budget=BUDGET)
            for mode in ('fixed', 'balanced')}


def dense(result, points=4001):
    return result.evaluate(np.linspace(0.0, result.final_time, points))


def generalized_force(robot, tr, mc):
    """-J^T tau must equal M_t X_ddot + N_t + G_t: the motion's inverse dynamics."""
    model = RobotModel(robot)
    tau_min_norm = model.inverse_dynamics(tr.X, tr.X_dot, tr.X_ddot, mc)
    P = robot.P
    D = tr.X.T[:, None, :] - P[None]                       # (m, n, 3)
    J = D / np.linalg.norm(D, axis=2, keepdims=True)
    return np.einsum('mni,nm->im', J, tr.tau), np.einsum('mni,nm->im', J, tau_min_norm)


def test_no_active_limit_gives_exactly_the_unconstrained_optimum():
    """Balanced Path 1 keeps T >= 0 and z >= 0 by itself: the same plan as without limits."""
    limited = plan(*PATH1, compare=False, time_budget=BUDGET)
    free = plan(*PATH1, robot=UNLIMITED, compare=False, time_budget=BUDGET)
    assert limited.success and not limited.constrained and limited.limits_feasible
    assert limited.objective == pytest.approx(free.objective, rel=1e-6)
    assert_allclose(limited.counterweights, free.counterweights, atol=1e-9)
    assert limited.active_limits == []


def test_unbalanced_path1_keeps_every_cable_taut(path1_unconstrained):
    """Unbalanced, cable 2 would push at t = 0; with T_min = 0 no cable pushes."""
    assert np.min(path1_unconstrained.min_tension) < -0.05
    result = plan(*PATH1, mode='fixed', time_budget=BUDGET)
    assert result.success and result.limits_feasible and result.constrained
    assert np.min(dense(result).T) >= -1e-6
    # the constrained optimum costs (a little) more
    assert result.objective >= path1_unconstrained.objective * (1 - 1e-9)
    assert result.objective <= path1_unconstrained.objective * (1 + 1e-4)


@pytest.mark.parametrize('mode', ['fixed', 'balanced'])
def test_min_tension_5_holds_densely_and_costs_more(path1_min_tension_5, path1_unconstrained,
                                                    mode):
    result = path1_min_tension_5[mode]
    assert result.success, result.message
    tr = dense(result)
    assert np.min(tr.T) >= 5.0 - 1e-6
    assert result.limits_feasible and result.constrained
    reference = path1_unconstrained if mode == 'fixed' else plan(
        *PATH1, robot=UNLIMITED, compare=False, time_budget=BUDGET)
    assert result.objective > reference.objective
    active = [a for a in result.active_limits if a['limit'] == 'min_tension']
    assert active and all(a['cable'] == 2 for a in active)
    assert active[0]['t_start'] == 0.0
    # the published torques are the inverse dynamics of the published motion
    force, force_id = generalized_force(result.robot, tr, result.counterweights)
    assert_allclose(force, force_id, atol=1e-9)


def test_binding_torque_limit(path1_unconstrained):
    peak = float(np.max(np.abs(dense(path1_unconstrained).tau)))
    robot = RobotParameters(max_torque=0.9 * peak, min_tension=-math.inf)
    result = plan(*PATH1, mode='fixed', robot=robot, compare=False, time_budget=BUDGET)
    assert result.success, result.message
    assert np.max(np.abs(dense(result).tau)) <= 0.9 * peak + 1e-6
    assert result.objective > path1_unconstrained.objective
    assert any(a['limit'] == 'max_torque' for a in result.active_limits)
    assert np.max(result.max_abs_torque) <= 0.9 * peak + 1e-6


def constrained_state(result, weight=1e-3, points=7):
    robot = result.robot
    system = ConstrainedSystem(robot, weight, 1e-4)
    t = np.linspace(0.0, result.final_time, points)
    return system, result.state(t), np.asarray(result.counterweights)


def test_control_law_minimises_the_augmented_hamiltonian(path1_min_tension_5):
    system, y, mc = constrained_state(path1_min_tension_5['fixed'])
    tau = system.control_law(y, mc)
    q, A, b = system._affine(y, mc)

    def H(x, k):
        g = A[k] @ x + b[k]
        return x @ x + q[k] @ x + relaxed_log(g, system._delta)[0] @ system._w

    for k in range(y.shape[1]):
        best = minimize(H, -0.5 * q[k], args=(k,), method='BFGS', options={'gtol': 1e-12})
        assert H(tau[:, k], k) <= best.fun + 1e-12
        assert_allclose(tau[:, k], best.x, atol=1e-6)


FOUR = ((-1, -1, 1.6), (1, -1, 1.6), (1, 1, 1.6), (-1, 1, 1.6))
# Limits that bind at some of the states of `binding_states` (and leave a feasible set).
BINDING = {3: {'min_tension': 15.0, 'max_tension': 60.0, 'max_torque': 0.58, 'min_height': 0.2},
           4: {'anchors': FOUR, 'min_tension': 10.0, 'max_torque': 0.5, 'min_height': 0.2}}


def binding_states(n_cables, points=21):
    """Robot with `BINDING` limits, and states of an unconstrained motion that breaks them."""
    robot = RobotParameters(**BINDING[n_cables])
    base = plan((0.3, -0.2, 1.0), (-0.2, 0.3, 0.6), 1.0, mode='fixed',
                counterweights=[0.5] * n_cables, robot=robot.without_limits(), compare=False,
                time_budget=BUDGET)
    return robot, base.state(np.linspace(0.0, 1.0, points)), np.full(n_cables, 0.5)


@pytest.mark.parametrize('n_cables', [3, 4])
@pytest.mark.parametrize('exact', [False, True], ids=['barrier', 'exact'])
def test_constrained_jacobians_match_finite_differences(n_cables, exact):
    robot, y, mc = binding_states(n_cables, points=9)
    system = ConstrainedSystem(robot, 1e-2, 1e-3, exact=exact)
    if exact:
        assert system.active_limits(y, mc).any()       # the arcs' Jacobians are tested
    assert_jacobians_match_finite_differences(system, y, mc)


def test_jacobians_match_finite_differences_where_the_limits_contradict():
    """
    At states where no torques keep every limit the exact law falls back to the barrier.

    With T >= 15 N and |tau| <= 0.3 N m, six of the nine states have no KKT point, three
    have active arcs: the Jacobian of that mixed law (the barrier's 2 I + A^T D A in the
    torque block, its multipliers kept) against central differences.
    """
    _, y, mc = binding_states(3, points=9)
    robot = RobotParameters(min_tension=15.0, max_tension=60.0, max_torque=0.3,
                            min_height=0.2)
    system = ConstrainedSystem(robot, 1e-2, 1e-3, exact=True)
    _, _, _, D, active = system._law(y, mc)
    barrier = np.any(D != 0.0, axis=1)
    assert barrier.any() and active[~barrier].any()      # both kinds of nodes
    assert_jacobians_match_finite_differences(system, y, mc)


@pytest.mark.parametrize('case', ['binding 3', 'binding 4', 'contradicting'])
def test_the_compiled_law_gives_what_the_numpy_path_gives(case):
    """
    law.c (affine terms, per-node QP and f in one C call) against the NumPy path.

    The same f, Jacobians, torques, active sets and trajectory, at states with active arcs
    and at states without a KKT point (where both take the barrier law).
    """
    if case == 'contradicting':
        _, y, mc = binding_states(3, points=9)
        robot = RobotParameters(min_tension=15.0, max_tension=60.0, max_torque=0.3,
                                min_height=0.2)
    else:
        robot, y, mc = binding_states(int(case[-1]), points=15)
    if not (codegen.jit_enabled() and codegen.c_compiler()):
        pytest.skip('no C compiler (or CABLE_BALANCE_PLANNER_JIT=0): NumPy only')
    compiled = ConstrainedSystem(robot, 1e-2, 1e-3, exact=True)
    assert compiled._compiled is not None       # law.c built and loaded
    numpy_path = ConstrainedSystem(robot, 1e-2, 1e-3, exact=True)
    numpy_path._compiled = None
    assert compiled.active_limits(y, mc).any()
    assert_array_equal(compiled.active_limits(y, mc), numpy_path.active_limits(y, mc))
    for name in ('fun', 'control_law'):
        a, b = getattr(compiled, name)(y, mc), getattr(numpy_path, name)(y, mc)
        assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
    for a, b in [*zip(compiled.fun_jac(y, mc), numpy_path.fun_jac(y, mc)),
                 *zip(compiled.trajectory(y, mc), numpy_path.trajectory(y, mc))]:
        assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


def test_one_system_gives_the_same_values_from_eight_threads_at_once():
    """The law's cache and warm starts are shared: concurrent callers must not mix them."""
    robot, y, mc = binding_states(3, points=41)
    system = ConstrainedSystem(robot, 1e-2, 1e-3, exact=True)
    sizes = list(range(5, 42, 4))               # more sizes than the cache keeps
    expected = {}
    for m in sizes:
        alone = ConstrainedSystem(robot, 1e-2, 1e-3, exact=True)
        expected[m] = (alone.fun(y[:, :m], mc), alone.fun_jac(y[:, :m], mc)[0])

    def work(k):
        out = []
        for r in range(30):
            m = sizes[(k + r) % len(sizes)]
            out.append((m, system.fun(y[:, :m], mc), system.fun_jac(y[:, :m], mc)[0]))
        return out

    with ThreadPoolExecutor(8) as pool:
        results = list(pool.map(work, range(8)))
    for out in results:
        for m, f, df_dy in out:
            assert_allclose(f, expected[m][0], rtol=1e-10, atol=1e-12)
            assert_allclose(df_dy, expected[m][1], rtol=1e-10, atol=1e-10)


def assert_jacobians_match_finite_differences(system, y, mc):
    """fun_jac of `system` against central differences of fun, in y and in mc."""
    n_cables = mc.size
    df_dy, df_dmc = system.fun_jac(y, mc)
    h = 1e-6
    for i in range(system.n_y):
        e = np.zeros_like(y)
        e[i] = h * (1.0 + np.abs(y[i]))
        fd = (system.fun(y + e, mc) - system.fun(y - e, mc)) / (2 * e[i])
        assert_allclose(df_dy[:, i], fd, rtol=1e-5, atol=1e-6 * (1 + np.abs(fd).max()))
    for j in range(n_cables):
        e = np.zeros(n_cables)
        e[j] = h
        fd = (system.fun(y, mc + e) - system.fun(y, mc - e)) / (2 * h)
        assert_allclose(df_dmc[:, j], fd, rtol=1e-5, atol=1e-6 * (1 + np.abs(fd).max()))


@pytest.mark.parametrize('n_cables', [3, 4])
def test_exact_law_is_the_constrained_minimiser_of_the_hamiltonian(n_cables):
    """
    The exact law against SLSQP on the Hamiltonian and limits of the NumPy model.

    min tau^T tau + psi_2^T X_ddot(tau) subject to T_min <= T_i <= T_max and
    |tau_i| <= tau_max, with X_ddot and T from test/numpy_model.py (eqs. 15, 20).
    """
    robot, y, mc = binding_states(n_cables)
    system = ConstrainedSystem(robot, 1e-3, 1e-4, exact=True)
    tau = system.control_law(y, mc)
    assert system.active_limits(y, mc).any(axis=0).sum() >= 2     # two kinds of arcs

    for k in range(y.shape[1]):
        X, V, psi_2 = y[0:3, k], y[3:6, k], y[9:12, k]

        def H(u):
            return u @ u + psi_2 @ numpy_model.forward_dynamics(X, V, u, mc, robot)

        def margins(u):
            A = numpy_model.forward_dynamics(X, V, u, mc, robot)
            T = numpy_model.tensions(X, V, A, u, mc, robot)
            g = np.concatenate([T - robot.min_tension, robot.max_tension - T,
                                robot.tau_max - u, robot.tau_max + u])
            return g[np.isfinite(g)]                        # the limits that are on

        best = minimize(H, np.zeros(n_cables), method='SLSQP',
                        constraints={'type': 'ineq', 'fun': margins},
                        options={'ftol': 1e-14, 'maxiter': 500})
        assert best.success, best.message
        assert np.min(margins(tau[:, k])) >= -1e-9
        assert H(tau[:, k]) <= best.fun + 1e-9
        assert_allclose(tau[:, k], best.x, atol=1e-5)


def test_sensitivity_with_active_limits_is_the_derivative_of_resolved_objectives():
    """Fixed mode with T_min = 5 N active: -mu(tf) = dJ/dmc, against re-solves at mc +- h."""
    robot = RobotParameters(min_tension=5.0)
    mc = np.array([0.6, 0.2, 1.5])
    options = {'compare': False, 'tol': 1e-6, 'time_budget': BUDGET}
    base = plan(*PATH1, mode='fixed', counterweights=mc, robot=robot, **options)
    assert base.success and base.constrained
    h = 1e-3
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        up, down = (plan(*PATH1, mode='fixed', counterweights=mc + s * e, robot=robot,
                         **options) for s in (1, -1))
        assert up.success and down.success, (up.message, down.message)
        fd = (up.objective - down.objective) / (2 * h)
        assert base.dJ_dmc[i] == pytest.approx(fd, rel=2e-3, abs=2e-5)


def test_balanced_with_active_limits_is_stationary_in_the_free_masses(path1_min_tension_5):
    result = path1_min_tension_5['balanced']
    free = [i for i in range(3) if i not in result.active_bounds]
    assert free
    assert_allclose(result.dJ_dmc[free], 0.0, atol=1e-6)


def test_counterweight_max_zero_holds_every_mass_at_zero():
    result = plan(*PATH1, robot=RobotParameters(counterweight_max=0.0), time_budget=BUDGET)
    assert result.success and result.mode == 'balanced'
    assert result.counterweights.tolist() == [0.0, 0.0, 0.0]
    assert result.active_bounds == [0, 1, 2]
    assert result.objective == pytest.approx(result.objective_unbalanced, rel=1e-9)


def test_masses_are_exactly_within_their_bounds():
    robot = RobotParameters(counterweight_max=1.0)
    result = plan(*PATH1, robot=robot, time_budget=BUDGET)
    assert result.success
    assert np.all(result.counterweights >= 0.0) and np.all(result.counterweights <= 1.0)
    assert 1.0 in result.counterweights.tolist()


def test_failed_results_carry_no_counterweights_and_say_what_was_tried():
    result = plan(*PATH1, time_budget=1e-3)
    assert not result.success and result.status == 'time_budget'
    assert result.counterweights is None
    assert 'tried: unconstrained indirect solve (time_budget)' in result.message
    out = to_json_dict(result)
    assert out['counterweights'] is None and 'trajectory' not in out


def test_solve_time_is_the_whole_call_and_the_budget_covers_the_comparison():
    result = plan(*PATH1, time_budget=2.0)
    assert result.success and result.objective_unbalanced is not None
    assert 0.0 < result.compare_time_ms < result.solve_time_ms


def test_initial_mesh_larger_than_the_mesh_limit_is_refused():
    with pytest.raises(ValueError, match=r'^initial_nodes \(100000\) must not exceed '
                                         r'max_nodes \(3000\)$'):
        plan(*PATH1, initial_nodes=100000)


def test_a_loose_solution_through_contradicting_limits_is_handed_to_the_barrier():
    """
    The exact law's loose solve of a task whose limits cannot all hold near the end.

    Balanced, T >= 5 N and |tau| <= 0.7888 N m (95 % of the unconstrained peak), seeded
    task 9 of test_limits_crosscheck.py: from the unconstrained optimum the loose solution
    passes through states where no torques keep both limits, where the law is the
    barrier's and f jumps. `solve_exact` says so ('limits') instead of refining the mesh
    at the jump (that took seconds to max_nodes); the plan then comes from the barrier
    continuation, and test_limits_crosscheck.py checks it against the direct method.
    """
    start, goal, tf = ((0.0553, -0.1573, 0.3444), (-0.0110, 0.2053, 0.5243), 0.6810)
    robot = RobotParameters(min_tension=5.0, max_torque=0.7888, min_height=-math.inf)
    free = plan(start, goal, tf, robot=robot.without_limits(), compare=False,
                time_budget=BUDGET)
    mc = np.asarray(free.counterweights)
    result, system = solve_exact(robot, Ends(np.array(start), np.array(goal)), free.mesh,
                                 free.state(free.mesh), mc, np.ones(3, bool),
                                 SolverOptions(), time.perf_counter() + BUDGET,
                                 balanced=True, mc_max=robot.counterweight_max,
                                 max_nodes=3000, weight=1e-3 * free.objective / tf,
                                 delta=1e-4)
    assert result.status == 'limits', result.status
    assert 'no torques keep every limit' in result.message
    samples = result.sol.sol(np.linspace(0.0, tf, 2001))
    assert system.contradicting(samples, result.mc).any()
    assert not system.contradicting(free.state(free.mesh[:3]), mc).any()   # at the start


def test_a_failure_lists_the_stages_it_tried_and_how_each_ended():
    """A slow balanced move (27 s, bench seed 7) within 0.5 s: every stage is named."""
    result = plan((-0.2592, -0.4993, 0.5971), (-0.1822, -0.2962, 1.4066), 27.2451,
                  compare=False, time_budget=0.5)
    assert not result.success and result.counterweights is None
    assert result.status in ('time_budget', 'no_convergence')
    assert result.message.count('; tried: ') == 1
    tried = result.message.split('; tried: ')[1].split(' -> ')
    assert tried[0].startswith('unconstrained indirect solve (')
    assert tried[1].startswith('coarse direct solve (')
    assert all(stage.endswith(')') for stage in tried)
