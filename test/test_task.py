"""
Tasks of several moves with one set of counterweights (`plan_task`).

References independent of the code under test: `direct_task_reference.solve_direct_task`
(one direct-method NLP over all moves and the common masses, IPOPT), finite differences of
re-solved totals for the gradient -sum mu_k(tf_k), and `plan` itself for one-move tasks.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
import math
import multiprocessing
import pickle

from cable_balance_planner import plan, plan_task
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.planning.moves import Move, solve_move
from cable_balance_planner.core.planning.task import task_summary
from direct_task_reference import solve_direct_task
import numpy as np
from numpy.testing import assert_allclose
import pytest

RTOL = 1e-4
# solver options of the comparisons: a generous time budget, so that a loaded machine does
# not turn a slow solve into a failure
OPTIONS = {'time_budget': 20.0}
PATH1_START, PATH1_GOAL = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3)
PATH2_GOAL = (0.35, 0.05, 1.2)
# Path 1's start -> Path 1's goal -> Path 2's goal -> back (paper Tables 2 and 5), 1 s each
CYCLE = ([PATH1_START, PATH1_GOAL, PATH2_GOAL], [1.0, 1.0, 1.0])


def random_task(seed, moves=5):
    """Return seeded (waypoints, times) of `moves` moves inside the paper robot's workspace."""
    rng = np.random.default_rng(seed)
    P = paper_robot().P[:, :2]
    points = [np.append(0.8 * rng.dirichlet([2.0] * 3) @ P, rng.uniform(0.3, 1.2))
              for _ in range(moves + 1)]
    return [tuple(p) for p in points], list(rng.uniform(0.6, 1.5, moves))


TASKS = {'cycle': (*CYCLE, True), 'random_a': (*random_task(11), False),
         'random_b': (*random_task(12), False)}


def moves_of(waypoints, times, cycle):
    points = list(waypoints) + ([waypoints[0]] if cycle else [])
    return [(points[k], points[k + 1], tf) for k, tf in enumerate(times)]


def direct(moves, **kwargs):
    robot = paper_robot()
    out = solve_direct_task(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                            robot.damping, robot.gravity, moves, **kwargs)
    assert out['success'], out['message']
    return out


@pytest.fixture(scope='module')
def balanced():
    return {name: plan_task(w, t, cycle=c, **OPTIONS) for name, (w, t, c) in TASKS.items()}


@pytest.mark.parametrize('name', TASKS)
def test_balanced_task_equals_the_direct_method(balanced, name):
    result = balanced[name]
    assert result.success, result.message
    reference = direct(moves_of(*TASKS[name]))
    J, J_dir = result.objective, reference['objective']
    assert abs(J / J_dir - 1.0) < RTOL, (J, J_dir)
    assert J <= J_dir * (1.0 + RTOL)
    assert_allclose(result.counterweights, reference['counterweights'], atol=1e-3)
    # every move of the indirect task is the direct method's move for the same masses
    assert_allclose([m.objective for m in result.moves], reference['objectives'], rtol=1e-3)


@pytest.mark.parametrize('name', TASKS)
def test_bounds_of_the_balanced_total(balanced, name):
    result = balanced[name]
    assert result.objective_per_move_optimal is not None
    assert result.objective_unbalanced is not None
    assert result.objective_per_move_optimal <= result.objective * (1.0 + 1e-9)
    assert result.objective <= result.objective_unbalanced
    # the lower bound is the sum of each move's own balanced optimum
    waypoints, times, cycle = TASKS[name]
    for move, own in zip(moves_of(waypoints, times, cycle), result.per_move_optimal):
        assert own.objective == plan(*move, compare=False, **OPTIONS).objective
    assert result.objective_per_move_optimal == pytest.approx(
        sum(r.objective for r in result.per_move_optimal), rel=1e-12)
    assert len(result.moves) == len(times)
    assert_allclose(result.waypoints[0], waypoints[0])
    if cycle:
        assert_allclose(result.waypoints[-1], waypoints[0])
    # stationary: the common masses make the total gradient vanish (free masses)
    free = [i for i in range(3) if i not in result.active_bounds]
    assert np.max(np.abs(result.dJ_dmc[free])) < 1e-3 * result.objective


def test_cycle_against_the_paper_numbers(balanced):
    """The cycle's moves include the paper's Path 1; their own optima are the paper's."""
    result = balanced['cycle']
    assert_allclose(result.per_move_optimal[0].counterweights, [0.9420, 0.0908, 2.0961],
                    atol=1e-3)
    assert result.per_move_optimal[0].objective == pytest.approx(0.1600, rel=0.01)
    # one set of masses costs more than each move's own, and far less than none
    assert result.objective_per_move_optimal < 0.5 * result.objective
    assert result.objective < 0.4 * result.objective_unbalanced


@pytest.mark.parametrize('name', ['cycle', 'random_a'])
def test_gradient_against_finite_differences(balanced, name):
    """dJ/dmc = -sum mu_k(tf_k) against central differences of re-solved totals."""
    waypoints, times, cycle = TASKS[name]
    mc = balanced[name].counterweights + np.array([0.3, -0.2, 0.25])
    tight = dict(OPTIONS, tol=1e-7)
    result = plan_task(waypoints, times, cycle=cycle, mode='fixed', counterweights=mc,
                       compare=False, **tight)
    assert result.success, result.message
    h = 1e-3
    fd = []
    for i in range(3):
        e = h * np.eye(3)[i]
        up, down = (plan_task(waypoints, times, cycle=cycle, mode='fixed',
                              counterweights=mc + s * e, compare=False, **tight).objective
                    for s in (1.0, -1.0))
        fd.append((up - down) / (2.0 * h))
    assert np.max(np.abs(result.dJ_dmc)) > 0.05          # far from stationary
    assert_allclose(result.dJ_dmc, fd, rtol=1e-4, atol=1e-6)
    assert_allclose(result.dJ_dmc, np.sum([m.dJ_dmc for m in result.moves], axis=0),
                    rtol=1e-12)


@pytest.mark.parametrize('mode', ['balanced', 'fixed'])
def test_one_move_task_is_plan(mode):
    mc = [0.5, 1.0, 1.5] if mode == 'fixed' else None
    single = plan(PATH1_START, PATH1_GOAL, 1.0, mode=mode, counterweights=mc, **OPTIONS)
    task = plan_task([PATH1_START, PATH1_GOAL], [1.0], mode=mode, counterweights=mc,
                     **OPTIONS)
    assert task.success and single.success
    assert task.objective == single.objective
    assert task.objective_unbalanced == single.objective_unbalanced
    assert np.array_equal(task.counterweights, single.counterweights)
    assert np.array_equal(task.dJ_dmc, single.dJ_dmc)
    assert task.active_bounds == single.active_bounds
    assert task.moves[0].objective == single.objective
    t = np.linspace(0.0, 1.0, 11)
    assert np.array_equal(task.moves[0].evaluate(t).tau, single.evaluate(t).tau)


def test_fixed_task_with_comparisons():
    waypoints, times, cycle = TASKS['cycle']
    mc = np.array([1.0, 2.0, 2.0])
    result = plan_task(waypoints, times, cycle=cycle, mode='fixed', counterweights=mc,
                       **OPTIONS)
    assert result.success, result.message
    assert np.array_equal(result.counterweights, mc)
    reference = direct(moves_of(waypoints, times, cycle), counterweights=mc)
    assert abs(result.objective / reference['objective'] - 1.0) < RTOL
    unbalanced = direct(moves_of(waypoints, times, cycle), counterweights=np.zeros(3))
    assert abs(result.objective_unbalanced / unbalanced['objective'] - 1.0) < RTOL
    assert result.objective_per_move_optimal < result.objective < result.objective_unbalanced


def test_process_pool_gives_the_serial_result(balanced):
    waypoints, times, cycle = TASKS['random_a']
    context = multiprocessing.get_context('forkserver')
    with ProcessPoolExecutor(2, mp_context=context) as pool:
        pooled = plan_task(waypoints, times, cycle=cycle, executor=pool, **OPTIONS)
    serial = balanced['random_a']
    assert pooled.success, pooled.message
    assert_allclose(pooled.counterweights, serial.counterweights, rtol=0, atol=1e-12)
    assert pooled.objective == pytest.approx(serial.objective, rel=1e-12)
    # the results came back through pickling and evaluate like the serial ones
    t = np.linspace(0.0, times[0], 7)
    assert_allclose(pooled.moves[0].evaluate(t).tau, serial.moves[0].evaluate(t).tau,
                    atol=1e-9)


def test_a_move_with_an_active_limit_crosses_a_process_boundary_with_its_law():
    """A pickled move (a pool's answer) evaluates with the control law of its limits."""
    start, goal, tf = (-0.2, -0.1, 0.6), (0.3, 0.2, 1.2), 1.0
    robot = replace(paper_robot(), max_torque=0.9)      # active on two cables
    move = solve_move(robot, Move(start, goal, tf), 'fixed', None, {'time_budget': 30.0})
    assert move.success and move.active_limits, move.message
    arrived = pickle.loads(pickle.dumps(move))
    t = np.linspace(0.0, tf, 201)
    assert np.max(np.abs(arrived.evaluate(t).tau)) <= 0.9 + 1e-6
    assert_allclose(arrived.evaluate(t).tau, move.evaluate(t).tau, atol=1e-9)


def test_dask_executor(balanced):
    distributed = pytest.importorskip('dask.distributed')
    waypoints, times, cycle = TASKS['cycle']
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        result = plan_task(waypoints, times, cycle=cycle, executor=client.get_executor(),
                           **OPTIONS)
    assert result.success, result.message
    assert_allclose(result.counterweights, balanced['cycle'].counterweights, atol=1e-12)


def test_sampled_task_rests_at_every_waypoint(balanced):
    result = balanced['random_b']
    tr = result.sample_rate(100.0)
    ends = np.concatenate([[0.0], np.cumsum(result.times)])
    assert tr.t[0] == 0.0 and tr.t[-1] == pytest.approx(ends[-1], abs=1e-12)
    assert np.all(np.diff(tr.t) > 0.0)
    for k, (t_k, X_k) in enumerate(zip(ends, result.waypoints)):
        i = int(np.argmin(np.abs(tr.t - t_k)))
        assert tr.t[i] == pytest.approx(t_k, abs=1e-12), k
        assert_allclose(tr.X[:, i], X_k, atol=1e-9)
        assert np.all(tr.X_dot[:, i] == 0.0) and np.all(tr.L_dot[:, i] == 0.0)
        assert np.all(tr.beta_dot[:, i] == 0.0)
    # between the waypoints the samples are those of the moves
    k = 2
    inside = (tr.t > ends[k]) & (tr.t < ends[k + 1])
    ref = result.moves[k].evaluate(tr.t[inside] - ends[k])
    assert_allclose(tr.tau[:, inside], ref.tau, rtol=1e-9, atol=1e-12)
    assert_allclose(tr.X_dot[:, inside], ref.X_dot, rtol=1e-9, atol=1e-12)


def test_task_json(balanced):
    result = balanced['cycle']
    data = task_summary(result, samples=11)
    assert data['objective'] == result.objective
    assert data['objective_unbalanced'] == result.objective_unbalanced
    assert data['objective_per_move_optimal'] == result.objective_per_move_optimal
    assert data['counterweights'] == result.counterweights.tolist()
    assert len(data['moves']) == 3
    assert sum(m['objective'] for m in data['moves']) == pytest.approx(data['objective'])
    first = data['moves'][0]
    assert first['start'] == list(PATH1_START) and first['goal'] == list(PATH1_GOAL)
    assert first['objective_per_move_optimal'] == result.per_move_optimal[0].objective
    assert len(first['trajectory']['t']) == 11
    assert math.isclose(data['reduction_percent'],
                        100.0 * (1.0 - result.objective / result.objective_unbalanced))


@pytest.mark.parametrize('waypoints, times, kwargs, match', [
    ([PATH1_START, (3.0, 0.0, 1.0)], [1.0], {}, r'waypoints\[1\] .* outside the workspace'),
    ([PATH1_START, PATH1_GOAL, PATH2_GOAL], [1.0, 0.0], {}, r'times\[1\] must be .* > 0'),
    ([PATH1_START, PATH1_GOAL, PATH2_GOAL], [1.0, -2.0], {}, r'times\[1\]'),
    ([PATH1_START, PATH1_GOAL], [1.0, 1.0], {}, r'one motion time per move: 1'),
    ([PATH1_START, PATH1_GOAL], [1.0], {'cycle': True}, r'one motion time per move: 2'),
    ([PATH1_START], [], {}, r'at least 2 points'),
    ([PATH1_START, (0.0, 0.0, float('nan'))], [1.0], {}, r'waypoints\[1\] must be finite'),
    ([PATH1_START, PATH1_GOAL], [1.0], {'counterweights': [1.0, 1.0, 1.0]},
     r"counterweights are given only in mode 'fixed'"),
    ([PATH1_START, PATH1_GOAL], [1.0], {'mode': 'fixed', 'counterweights': [1.0, -1.0, 0.0]},
     r'counterweights must be finite and >= 0'),
    ([PATH1_START, PATH1_GOAL], [1.0], {'bogus': 1}, r'unknown solver option'),
])
def test_bad_tasks(waypoints, times, kwargs, match):
    with pytest.raises(ValueError, match=match):
        plan_task(waypoints, times, **kwargs)


def frozen_path_cost(result, mc, points=4001):
    """Effort of `result`'s motion with the masses mc: inverse dynamics of the NumPy model."""
    import numpy_model as ref
    robot = result.robot
    t = np.linspace(0.0, result.final_time, points)
    tr = result.evaluate(t)
    tau = []
    for k in range(t.size):
        M_t, N_t, G_t, J = ref.matrices(tr.X[:, k], tr.X_dot[:, k], mc, robot)
        tau.append(np.linalg.solve(J.T, -(M_t @ tr.X_ddot[:, k] + N_t + G_t)))
    f = np.sum(np.square(tau), axis=1)
    h = t[1] - t[0]
    return float(h / 3.0 * (f[0] + f[-1] + 4.0 * f[1:-1:2].sum() + 2.0 * f[2:-1:2].sum()))


def test_frozen_path_bound_is_the_effort_of_the_old_motion():
    """The bound of repair(): quadratic in mc along a motion held fixed, above the optimum."""
    from cable_balance_planner.core.planning.balancing import frozen_path_bound, path_hessian
    waypoints, times, _ = TASKS['random_a']
    mc0, mc1 = np.array([1.0, 1.5, 2.0]), np.array([1.4, 1.2, 2.5])
    old = plan(waypoints[0], waypoints[1], times[0], mode='fixed', counterweights=mc0,
               compare=False, tol=1e-7, **OPTIONS)
    new = plan(waypoints[0], waypoints[1], times[0], mode='fixed', counterweights=mc1,
               compare=False, tol=1e-7, **OPTIONS)
    bound = frozen_path_bound(old, path_hessian(old), mc1)
    assert bound == pytest.approx(frozen_path_cost(old, mc1), rel=1e-6)
    assert frozen_path_bound(old, path_hessian(old), mc0) == old.objective
    assert new.objective < bound
    # the optimum lies below it by a second-order amount only
    assert bound - new.objective < 0.05 * (bound - old.objective - old.dJ_dmc @ (mc1 - mc0))


def test_repair_replaces_a_worse_extremal():
    """A long move whose fixed-mode solve can land on a costlier extremal (J ~ 4.24)."""
    from cable_balance_planner.core.indirect.bvp import SolverOptions
    from cable_balance_planner.core.planning.balancing import (frozen_path_bound,
                                                               path_hessian, repair)
    from cable_balance_planner.core.planning.moves import Move, MoveSolver
    move = Move((0.26466597296382965, 0.082799301605607, 0.9783815143598537),
                (-0.14469789757110196, -0.3651296168272766, 1.3555765569912557),
                1.5369431032047072)
    near, mc = np.array([1.9221, 1.49666, 1.64226]), np.array([1.92194, 1.49639, 1.64203])
    solver = MoveSolver(paper_robot(), [move], SolverOptions(time_budget=20.0))
    reference = solver.run([(0, 'fixed', near)])[0]
    first = solver.run([(0, 'fixed', mc)])[0]
    bound = frozen_path_bound(reference, path_hessian(reference), mc)
    assert reference.success and first.success
    assert bound == pytest.approx(reference.objective, rel=1e-3)      # 0.4437
    results, repaired = repair(solver, mc, [first], [(reference, path_hessian(reference))])
    assert results[0].success
    assert results[0].objective <= bound * (1 + 1e-6)
    assert repaired == (1 if first.objective > bound * 1.001 else 0)
