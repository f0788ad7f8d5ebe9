"""
Constrained plans against the independent direct method with the same limits (issue 8).

`direct_reference.solve_direct` states the model on its own, discretises the torques and
optimises with IPOPT, the limits being inequality constraints that hold on a dense
re-integration of its torques; its objective is that of a feasible motion, so it bounds the
continuous constrained optimum from above (by up to 1.5e-4 relative at N = 60 and 4e-5 at
N = 120, module docstring: where the plan is lower than the N = 60 answer by more than half
the tolerance, the oracle is refined to N = 120 and 240).
Every constrained plan of the core must reach it to 1e-4 relative, never be higher by more
than that, keep the limits on 2000 samples of its continuous solution, and its sampled
torques must produce its sampled motion (eq. 18, evaluated with the oracle's own model).

Tasks: the paper's Path 1 with `min_tension` 0 and 5 N and with `max_torque` at 90 % of
the unconstrained peak, a slow move that dives below the floor without `min_height`,
seeded random tasks on the paper robot and on a four-cable robot, both modes; each checks
that its limit is active (the unconstrained oracle violates it). `fastest_time` is checked
against the direct method's bisection on two tasks.

The oracle's answers of the 30 seeded random cases are stored in
`limits_crosscheck_reference.json` (the oracle takes 2-9 s per case, 150 s of the suite; the
core 0.03-1 s): the limit values, the unconstrained optimum's objective and the limits it
breaks, and the constrained objective, refined as `oracle_reference` does. They are
written by ``python test/test_limits_crosscheck.py --write-reference`` (with the venv's
Python, from the repository root; it re-solves every stored case). The named cases (Path 1,
the floor, four-cable Path 1, paper9 with both limits) ask the oracle live, and
`test_the_stored_answers_are_the_oracles` re-solves two stored cases to show the table is
what the oracle gives.

Every test is skipped until the core exposes `cable_balance_planner.fastest_time`.
"""

import argparse
import json
import math
import os
import re

import cable_balance_planner as planner_module
import direct_reference as ref
import numpy as np
import pytest

pytestmark = pytest.mark.skipif(not hasattr(planner_module, 'fastest_time'),
                                reason='the constrained core (fastest_time) has not landed')

RTOL = 1e-4
N_SAMPLES = 2000
TENSION_TOL = 1e-6  # N
TORQUE_TOL = 1e-6  # N m
HEIGHT_TOL = 1e-6  # m
DYNAMICS_TOL = 1e-6  # N m, residual of M_t X_ddot + N_t + G_t + J^T tau
FASTEST_TOL = 5e-3  # s

PAPER = ref.paper_anchors()
FOUR = np.array([[1.0, 1.0, 1.6], [-1.0, 1.0, 1.6], [-1.0, -1.0, 1.6], [1.0, -1.0, 1.6]])
OFF = {'min_tension': -math.inf, 'max_tension': math.inf, 'max_torque': math.inf,
       'min_height': -math.inf}
PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
# A slow move whose unconstrained optimum dives to z = -0.44 m (seeded search,
# numpy.random.default_rng(5), task 4; see test_direct_reference_limits.py).
FLOOR_TASK = ((-0.1988, 0.2374, 0.4542), (-0.0657, 0.1062, 0.4853), 5.1125)


def random_tasks(anchors, seed, count, tf_range):
    """Return `count` seeded (start, goal, tf) inside 80 % of the anchors' hull."""
    rng = np.random.default_rng(seed)
    xy = np.asarray(anchors)[:, :2]
    tasks = []
    for _ in range(count):
        ends = [tuple(np.append(0.8 * rng.dirichlet([2.0] * len(xy)) @ xy,
                                rng.uniform(0.3, 1.2))) for _ in range(2)]
        tasks.append((ends[0], ends[1], float(rng.uniform(*tf_range))))
    return tasks


def case_table():
    """
    Return the cases: name -> (anchors, (start, goal, tf), mode, limits).

    ``limits`` maps a limit name to its value; ``max_torque`` given as ``('peak', f)``
    means ``f`` times the unconstrained oracle's peak torque of the same task and mode.
    The random tasks alternate between a tension floor of 5 N with a torque limit at 95 % of
    the peak, and the default tension floor of 0 N with a torque limit at 90 % of the peak:
    the torque limit makes every task a constrained one, the tension floors bind on some.
    """
    cases = {
        'path1-fixed-tmin0': (PAPER, PATH1, 'fixed', {'min_tension': 0.0}),
        'path1-fixed-tmin5': (PAPER, PATH1, 'fixed', {'min_tension': 5.0}),
        'path1-fixed-torque90': (PAPER, PATH1, 'fixed', {'max_torque': ('peak', 0.9)}),
        'path1-balanced-tmin5': (PAPER, PATH1, 'balanced', {'min_tension': 5.0}),
        'floor-fixed': (PAPER, FLOOR_TASK, 'fixed', {'min_height': 0.0}),
        # the minimum-norm torques of four cables slacken cable 2 (-1.2 N, issue 8)
        'four-path1-balanced-tmin0': (FOUR, PATH1, 'balanced', {'min_tension': 0.0}),
    }
    menus = ({'min_tension': 5.0, 'max_torque': ('peak', 0.95)},
             {'min_tension': 0.0, 'max_torque': ('peak', 0.9)})
    paper_tasks = random_tasks(PAPER, 11, 10, (0.55, 1.5))
    # its exact law's loose solutions pass through states where no torques keep both
    # limits (near the end): the barrier continuation answers (`exact.solve_exact`)
    cases['paper9-balanced-tmin5-torque95'] = (PAPER, paper_tasks[9], 'balanced',
                                               menus[0])
    for robot, anchors, tasks in (
            ('paper', PAPER, paper_tasks),
            ('four', FOUR, random_tasks(FOUR, 12, 5, (0.55, 1.5)))):
        for k, task in enumerate(tasks):
            for mode in ('fixed', 'balanced'):
                cases[f'{robot}{k}-{mode}'] = (anchors, task, mode, menus[k % 2])
    return cases


CASES = case_table()
REFERENCE_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                              'limits_crosscheck_reference.json')
# the seeded random cases, whose oracle answers are stored
STORED = tuple(name for name in CASES if re.fullmatch(r'(paper|four)\d+-(fixed|balanced)', name))


def robot_kwargs():
    """Return the model numbers of the paper's Table 1 as `solve_direct` reads them."""
    return {**ref.PAPER_ROBOT}


def core_robot(anchors, limits):
    """Return the core's RobotParameters with exactly the given limits (others off)."""
    values = dict(OFF, **limits)
    return planner_module.RobotParameters(anchors=tuple(map(tuple, anchors)), **values)


def oracle(anchors, task, mode, limits, **kwargs):
    """Solve the task with the direct method (fixed mode: mc = 0)."""
    start, goal, tf = task
    mc = np.zeros(len(anchors)) if mode == 'fixed' else None
    return ref.solve_direct(anchors, **robot_kwargs(), start=start, goal=goal, final_time=tf,
                            counterweights=mc, mc_lower=0.0, mc_upper=np.inf,
                            **{**OFF, **limits}, **kwargs)


def violates(sol, limits):
    """Return the limits the (unconstrained) direct solution violates on its dense samples."""
    dense, broken = sol.dense, []
    if dense['T'].min() < limits.get('min_tension', -math.inf) - 1e-3:
        broken.append('min_tension')
    if dense['T'].max() > limits.get('max_tension', math.inf) + 1e-3:
        broken.append('max_tension')
    if np.abs(dense['tau']).max() > np.min(limits.get('max_torque', math.inf)) + 1e-6:
        broken.append('max_torque')
    if dense['X'][2].min() < limits.get('min_height', -math.inf) - 1e-4:
        broken.append('min_height')
    return broken


def core_plan(name, limits):
    """Plan case `name` with the core under `limits` (resolved values)."""
    anchors, (start, goal, tf), mode, _ = CASES[name]
    # a generous budget: these tests check accuracy (benchmarks/bench_limits.py: speed)
    return planner_module.plan(start, goal, tf, mode=mode, robot=core_robot(anchors, limits),
                               compare=False, time_budget=30.0)


def oracle_limits(name):
    """Return case `name`'s limit values and its unconstrained oracle solution."""
    anchors, task, mode, spec = CASES[name]
    free = oracle(anchors, task, mode, {})
    assert free.success, free.message
    limits = {}
    for key, value in spec.items():
        if isinstance(value, tuple):  # a fraction of the unconstrained peak torque
            value = value[1] * float(np.abs(free.dense['tau']).max())
        limits[key] = value
    return limits, free


def oracle_reference(name, result=None, unconstrained=None):
    """
    Return the oracle's answer of case `name`: what the tests compare the core with.

    Keys: ``limits`` (values), ``free_objective`` and ``free_breaks`` (the unconstrained
    optimum and the limits it breaks), ``objective_60`` (the constrained oracle at
    N = 60) and ``objective``: the lowest feasible oracle objective, with, where the core's
    plan `result` is lower by more than half the tolerance, the oracle restarted from the
    core's masses (balanced: another basin) and refined to N = 120 and 240 (its excess at
    N = 60 reaches 1.5e-4 on strongly constrained tasks, module docstring of
    direct_reference.py); each is a feasible motion, so an upper bound of the optimum.
    `unconstrained`: what `oracle_limits` returned, if it was called already.
    """
    anchors, task, mode, _ = CASES[name]
    limits, free = unconstrained or oracle_limits(name)
    constrained = oracle(anchors, task, mode, limits)
    assert constrained.success, constrained.message
    J_dir = constrained.objective
    if result is not None and result.success:
        masses = ({'initial_counterweights': result.counterweights} if mode == 'balanced'
                  else {})
        if mode == 'balanced' and result.objective < J_dir * (1.0 - RTOL):
            again = oracle(anchors, task, mode, limits, **masses)
            if again.success and max(again.violation.values()) <= 1e-6:
                J_dir = min(J_dir, again.objective)
        for n_intervals in (120, 240):
            if result.objective >= J_dir * (1.0 - 0.5 * RTOL):
                break
            finer = oracle(anchors, task, mode, limits, n_intervals=n_intervals, **masses)
            if finer.success and max(finer.violation.values()) <= 1e-6:
                J_dir = min(J_dir, finer.objective)
    return {'limits': limits, 'free_objective': float(free.objective),
            'free_breaks': violates(free, limits),
            'objective_60': float(constrained.objective), 'objective': float(J_dir)}


def live_reference(name):
    """Return (the oracle's answer, the core's plan) of case `name`, both solved now."""
    unconstrained = oracle_limits(name)
    result = core_plan(name, unconstrained[0])
    return oracle_reference(name, result, unconstrained), result


def stored_reference():
    """Return the stored oracle answers: case name -> `oracle_reference` dict."""
    with open(REFERENCE_FILE) as f:
        return json.load(f)['cases']


class Cache:
    """Oracle answers and core results, computed (or read) once per module."""

    def __init__(self):
        self.results = {}
        self.stored = stored_reference()

    def get(self, name):
        if name not in self.results:
            self.results[name] = self._compute(name)
        return self.results[name]

    def _compute(self, name):
        if name in STORED:
            reference = self.stored[name]
            result = core_plan(name, reference['limits'])
        else:
            reference, result = live_reference(name)
        return {'reference': reference, 'limits': reference['limits'], 'result': result}


@pytest.fixture(scope='module')
def cache():
    return Cache()


@pytest.mark.parametrize('name', CASES)
def test_constrained_plan_equals_the_direct_method(cache, name):
    _, _, mode, _ = CASES[name]
    entry = cache.get(name)
    reference, limits, result = entry['reference'], entry['limits'], entry['result']
    # the task is a constrained one: without the limits the optimum breaks one of them
    assert reference['free_breaks'], (name, limits)
    assert result.success, f'{result.status}: {result.message}'
    assert result.status == 'success'
    assert result.limits_feasible
    J_dir = reference['objective']
    hint = ('' if name not in STORED else '; if the core found a lower basin, rerun '
            '`python test/test_limits_crosscheck.py --write-reference`')
    assert abs(result.objective / J_dir - 1.0) < RTOL, (result.objective, J_dir, hint)
    assert result.objective <= J_dir * (1.0 + RTOL), (result.objective, J_dir)
    # a limit never helps
    assert result.objective > reference['free_objective'] * (1.0 - 1e-6)
    if mode == 'balanced':
        assert np.all(np.asarray(result.counterweights) >= 0.0)


@pytest.mark.parametrize('name', ['paper3-balanced', 'four1-fixed'])
def test_the_stored_answers_are_the_oracles(name):
    """Two stored cases re-solved by the oracle: the table is what the oracle gives."""
    stored = stored_reference()[name]
    now = oracle_reference(name)        # without the core's plan: no refinement
    assert now['limits'].keys() == stored['limits'].keys()
    for key, value in now['limits'].items():
        assert value == pytest.approx(stored['limits'][key], rel=1e-6)
    assert now['free_breaks'] == stored['free_breaks']
    assert now['free_objective'] == pytest.approx(stored['free_objective'], rel=1e-6)
    assert now['objective_60'] == pytest.approx(stored['objective_60'], rel=1e-6)
    assert stored['objective'] <= stored['objective_60']


def test_every_seeded_case_is_stored():
    assert set(stored_reference()) == set(STORED)


@pytest.mark.parametrize('name', CASES)
def test_limits_hold_on_dense_samples(cache, name):
    anchors, task, mode, _ = CASES[name]
    entry = cache.get(name)
    limits, result = entry['limits'], entry['result']
    assert result.success, f'{result.status}: {result.message}'
    tr = result.evaluate(np.linspace(0.0, task[2], N_SAMPLES))
    T, tau, z = np.asarray(tr.T), np.asarray(tr.tau), np.asarray(tr.X)[2]
    values = dict(OFF, **limits)
    assert T.min() >= values['min_tension'] - TENSION_TOL
    assert T.max() <= values['max_tension'] + TENSION_TOL
    tau_max = np.broadcast_to(np.asarray(values['max_torque'], dtype=float), (len(anchors),))
    assert np.all(np.abs(tau) <= tau_max[:, None] + TORQUE_TOL)
    assert z.min() >= values['min_height'] - HEIGHT_TOL


@pytest.mark.parametrize('name', CASES)
def test_sampled_torques_are_the_inverse_dynamics(cache, name):
    """-J^T tau = M_t X_ddot + N_t + G_t (eq. 18, the oracle's model) and T is eq. (15)."""
    anchors, task, mode, _ = CASES[name]
    result = cache.get(name)['result']
    assert result.success, f'{result.status}: {result.message}'
    tr = result.evaluate(np.linspace(0.0, task[2], 200))
    mc = np.asarray(result.counterweights, dtype=float)
    args = {'counterweights': mc, 'X': np.asarray(tr.X), 'X_dot': np.asarray(tr.X_dot),
            'X_ddot': np.asarray(tr.X_ddot)}
    residual = ref.inverse_dynamics_residual(anchors, **robot_kwargs(), **args,
                                             tau=np.asarray(tr.tau))
    assert np.abs(residual).max() < DYNAMICS_TOL
    T = ref.tensions(anchors, **robot_kwargs(), **args, tau=np.asarray(tr.tau))
    np.testing.assert_allclose(np.asarray(tr.T), T, atol=TENSION_TOL)


def test_the_random_cases_are_many_enough():
    paper = {name for name in CASES if name.startswith('paper')}
    four = {name for name in CASES if name.startswith('four')}
    assert len(paper) >= 20 and len(four) >= 10  # 10 and 5 tasks, both modes


# (anchors, start, goal, mode, limits): fastest feasible motion times. The direct
# bisection (`ref.direct_fastest_time`, tol 1e-3 s, N = 60) gives 0.4825 s (Path 1 with
# slack-free cables: cable 2 would push on a faster move) and 0.5948 s (Path 2 with
# 1.5 N m motors; that bisection is test_direct_reference_limits.py's own test). The test
# brackets the core's answer with the direct method instead of repeating the bisection
# (two solves instead of six: 50 s less): the direct problem is feasible FASTEST_TOL above
# it and not FASTEST_TOL below it, which is |tf - tf_direct| < FASTEST_TOL, as feasibility
# is monotone in tf on these moves.
FASTEST = {
    'path1-fixed-tmin0': (PAPER, PATH1[0], PATH1[1], 'fixed', {'min_tension': 0.0}),
    'path2-fixed-torque': (PAPER, (-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 'fixed',
                           {'min_tension': 0.0, 'max_torque': 1.5}),
}
# IPOPT iterations of the direct solve below the answer: the feasible solves near it take
# 20-50, so a solve that needs more counts as infeasible (the convention of
# `ref.direct_fastest_time`); an infeasible one then stops after 100 instead of detecting
# infeasibility in 200-250 (20 s).
BELOW_MAX_ITER = 100


def direct_feasible(anchors, start, goal, tf, mc, limits, max_iter=200):
    """Whether the direct method finds a motion in tf that keeps the limits (dense, 1e-7)."""
    sol = ref.solve_direct(anchors, **robot_kwargs(), start=start, goal=goal, final_time=tf,
                           counterweights=mc, **{**OFF, **limits}, n_intervals=60, tol=1e-8,
                           max_iter=max_iter)
    return ref.limits_kept(sol)


@pytest.mark.slow
@pytest.mark.parametrize('name', FASTEST)
def test_fastest_time_agrees_with_the_direct_method(name):
    anchors, start, goal, mode, limits = FASTEST[name]
    mc = np.zeros(len(anchors)) if mode == 'fixed' else None
    robot = core_robot(anchors, limits)
    tf = planner_module.fastest_time(start, goal, mode=mode,
                                     counterweights=None if mc is None else mc, robot=robot)
    margin = 0.8 * FASTEST_TOL
    assert direct_feasible(anchors, start, goal, tf + margin, mc, limits), tf
    assert not direct_feasible(anchors, start, goal, tf - margin, mc, limits,
                               BELOW_MAX_ITER), tf
    # and the core agrees with itself: feasible just above, infeasible just below
    above = planner_module.plan(start, goal, tf + 2e-3, mode=mode, counterweights=mc,
                                robot=robot)
    assert above.success, f'{above.status}: {above.message}'
    below = planner_module.plan(start, goal, tf - 5e-3, mode=mode, counterweights=mc,
                                robot=robot)
    assert not below.success
    # an infeasible plan carries the fastest time its own budget found (test_infeasible.py)
    assert abs(below.fastest_feasible_time - tf) < FASTEST_TOL


def write_reference():
    """Solve every stored case with the oracle (and the core) and write REFERENCE_FILE."""
    cases = {}
    for name in STORED:
        cases[name], _ = live_reference(name)
        print(name, cases[name]['objective'], flush=True)
    with open(REFERENCE_FILE, 'w') as f:
        json.dump({'note': 'written by python test/test_limits_crosscheck.py '
                           '--write-reference: the direct oracle (direct_reference.py) '
                           'on the seeded random cases of case_table()',
                   'cases': cases}, f, indent=1, sort_keys=True)
        f.write('\n')


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=write_reference.__doc__)
    parser.add_argument('--write-reference', action='store_true', required=True)
    parser.parse_args()
    write_reference()
