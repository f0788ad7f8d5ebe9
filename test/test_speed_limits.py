"""
Motor speed limits (issue 20): |L_dot_i| <= max_speed_i along the whole motion.

The core's plans with `robot.max_speed` against the independent direct method of
`direct_reference.py` with the same limit (its own statement of L_dot = (X - P_i) . X_dot /
|X - P_i|, constrained at its nodes and substep ends and kept on a dense re-integration):
J within 1e-4 relative on seeded tasks of the paper robot and a four-cable robot, both
modes, each with the limit at `FRACTION` of the unconstrained optimum's peak cable speed
(so the limit is active); the cable speeds of the continuous solution within the limit on
dense samples (1e-6 m/s), computed here from the sampled X and X_dot; an infeasible request
answered 'infeasible' with the cable, the time and the fastest feasible motion time; the
node's pulley rates within max_speed / r; the parameter in the parameters file and the JSON.

The oracle's answers of the seeded cases are stored in `speed_limits_reference.json` (the
oracle takes 10-17 s per case): ``python test/test_speed_limits.py --write-reference`` (with
the venv's Python, from the repository root) re-solves them;
`test_the_stored_answer_is_the_oracles` re-solves one case live.
"""

import argparse
import json
import math
import os
import subprocess

import cable_balance_planner as cbp
from cable_balance_planner.core.direct.direct import solve_coarse
from cable_balance_planner.core.planning.config import config_from_params, flatten
from cable_balance_planner.core.report import to_json_dict
import direct_reference as ref
import numpy as np
import pytest

RTOL = 1e-4
SPEED_TOL = 1e-6        # m/s
N_SAMPLES = 4000
FRACTION = 0.8          # the limit, as a fraction of the unconstrained peak cable speed
PAPER = ref.paper_anchors()
FOUR = np.array([[1.0, 1.0, 1.6], [-1.0, 1.0, 1.6], [-1.0, -1.0, 1.6], [1.0, -1.0, 1.6]])
OFF = {'min_tension': -math.inf, 'max_tension': math.inf, 'max_torque': math.inf,
       'min_height': -math.inf}
PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
REFERENCE_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                              'speed_limits_reference.json')


def random_tasks(anchors, seed, count, tf_range=(0.55, 1.5)):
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
    """Return name -> (anchors, (start, goal, tf), mode): two tasks per robot, both modes."""
    cases = {}
    for robot, anchors, seed in (('paper', PAPER, 21), ('four', FOUR, 22)):
        for k, task in enumerate(random_tasks(anchors, seed, 2)):
            for mode in ('fixed', 'balanced'):
                cases[f'{robot}{k}-{mode}'] = (anchors, task, mode)
    return cases


CASES = case_table()


def oracle(anchors, task, mode, **kwargs):
    """Solve the task with the direct method (fixed mode: mc = 0), no other limit."""
    start, goal, tf = task
    mc = np.zeros(len(anchors)) if mode == 'fixed' else None
    return ref.solve_direct(anchors, **ref.PAPER_ROBOT, start=start, goal=goal, final_time=tf,
                            counterweights=mc, **OFF, **kwargs)


def core_robot(anchors, max_speed, **limits):
    """Return the core's robot with the given speed limit (and only the given others)."""
    return cbp.RobotParameters(anchors=tuple(map(tuple, anchors)),
                               **dict(OFF, **limits), max_speed=max_speed)


def core_plan(name, max_speed):
    """Plan case `name` with the core (a generous budget: these tests check accuracy)."""
    anchors, (start, goal, tf), mode = CASES[name]
    return cbp.plan(start, goal, tf, mode=mode, robot=core_robot(anchors, max_speed),
                    compare=False, time_budget=30.0)


def oracle_reference(name, refine=False):
    """
    Return the oracle's answer of case `name`.

    Keys: ``free_objective`` and ``free_peak_speed`` (the unconstrained optimum),
    ``max_speed`` (`FRACTION` of that peak), ``objective_60`` (the constrained oracle at
    N = 60) and ``objective``: the lowest feasible oracle objective; with `refine`, refined
    to N = 120 and 240 (balanced: restarted from the core's masses too) where the core's
    plan is lower by more than half the tolerance. Every one is a feasible motion, so an
    upper bound of the optimum.
    """
    anchors, task, mode = CASES[name]
    free = oracle(anchors, task, mode)
    assert free.success, free.message
    peak = float(np.abs(free.dense['L_dot']).max())
    v_max = FRACTION * peak
    constrained = oracle(anchors, task, mode, max_speed=v_max)
    assert constrained.success and ref.limits_kept(constrained), constrained.message
    J_dir = constrained.objective
    result = core_plan(name, v_max) if refine else None
    if result is not None and result.success:
        masses = ({'initial_counterweights': result.counterweights} if mode == 'balanced'
                  else {})
        for n_intervals in (60, 120, 240):
            if result.objective >= J_dir * (1.0 - 0.5 * RTOL):
                break
            if n_intervals == 60 and not masses:
                continue
            finer = oracle(anchors, task, mode, max_speed=v_max, n_intervals=n_intervals,
                           **masses)
            if ref.limits_kept(finer):
                J_dir = min(J_dir, finer.objective)
    return {'free_objective': float(free.objective), 'free_peak_speed': peak,
            'max_speed': v_max, 'objective_60': float(constrained.objective),
            'objective': float(J_dir)}


def stored_reference():
    """Return the stored oracle answers: case name -> `oracle_reference` dict."""
    with open(REFERENCE_FILE) as f:
        return json.load(f)['cases']


def cable_speeds(anchors, X, X_dot):
    """L_dot_i = (X - P_i) . X_dot / |X - P_i| of sampled motions, shape (n, m)."""
    d = X[None, :, :] - np.asarray(anchors)[:, :, None]
    return np.sum(d * X_dot[None], axis=1) / np.linalg.norm(d, axis=1)


@pytest.fixture(scope='module')
def plans():
    """Return name -> (stored reference, the core's plan) of every case, solved once."""
    stored = stored_reference()
    return {name: (stored[name], core_plan(name, stored[name]['max_speed']))
            for name in CASES}


def test_every_case_is_stored():
    assert set(stored_reference()) == set(CASES)
    assert {CASES[name][2] for name in CASES} == {'fixed', 'balanced'}
    assert {len(CASES[name][0]) for name in CASES} == {3, 4}


@pytest.mark.parametrize('name', CASES)
def test_speed_limited_plan_equals_the_direct_method(plans, name):
    reference, result = plans[name]
    assert result.success, f'{result.status}: {result.message}'
    assert result.limits_feasible
    J_dir = reference['objective']
    assert abs(result.objective / J_dir - 1.0) < RTOL, (result.objective, J_dir)
    # the limit is active (the unconstrained optimum breaks it) and never helps
    assert reference['free_peak_speed'] > reference['max_speed'] * 1.2
    assert result.objective > reference['free_objective'] * (1.0 + 1e-4)
    assert any(a['limit'] == 'max_speed' for a in result.active_limits)


@pytest.mark.parametrize('name', CASES)
def test_cable_speeds_hold_on_dense_samples(plans, name):
    reference, result = plans[name]
    anchors, task, _ = CASES[name]
    assert result.success, f'{result.status}: {result.message}'
    tr = result.evaluate(np.linspace(0.0, task[2], N_SAMPLES))
    speeds = cable_speeds(anchors, np.asarray(tr.X), np.asarray(tr.X_dot))
    np.testing.assert_allclose(np.asarray(tr.L_dot), speeds, atol=1e-12)
    v_max = reference['max_speed']
    assert np.abs(speeds).max() <= v_max + SPEED_TOL
    assert np.abs(speeds).max() >= v_max - 1e-3              # it rides the limit
    np.testing.assert_allclose(result.max_abs_cable_speed, np.abs(speeds).max(axis=1),
                               atol=1e-3)


def test_the_stored_answer_is_the_oracles():
    """One stored case re-solved by the oracle: the table is what the oracle gives."""
    name = 'four0-fixed'
    stored, now = stored_reference()[name], oracle_reference(name)
    for key in ('free_objective', 'free_peak_speed', 'max_speed', 'objective_60'):
        assert now[key] == pytest.approx(stored[key], rel=1e-6), key
    assert stored['objective'] <= stored['objective_60']


def test_pulley_rates_stay_within_max_speed_over_r(plans):
    """The node's ~/pulley_trajectory velocities: |beta_dot| <= max_speed / r."""
    messages = pytest.importorskip('cable_balance_planner.ros.messages')
    from std_msgs.msg import Header
    for name in ('paper0-fixed', 'four1-balanced'):
        reference, result = plans[name]
        msg = messages.pulley_trajectory(Header(frame_id='world'), result.sample_rate(200.0))
        rates = np.array([p.velocities for p in msg.points])
        r = result.robot.pulley_radius
        assert np.abs(rates).max() <= (reference['max_speed'] + SPEED_TOL) / r
        assert np.abs(rates).max() >= (reference['max_speed'] - 1e-2) / r


def test_json_reports_the_cable_speeds_and_the_limit(plans):
    reference, result = plans['paper1-balanced']
    out = json.loads(json.dumps(to_json_dict(result, samples=11)))
    assert out['limits']['max_speed'] == [reference['max_speed']] * 3
    assert len(out['max_abs_cable_speed']) == 3
    assert max(out['max_abs_cable_speed']) <= reference['max_speed'] + SPEED_TOL
    arcs = [a for a in out['active_limits'] if a['limit'] == 'max_speed']
    assert arcs and all(0.0 < a['t_start'] <= a['t_end'] < result.final_time for a in arcs)


# Path 1 in 0.8 s needs 1.59 m/s on cable 2, which must change its length by 1.227 m: with
# 1 m/s no motion shorter than 1.227 s exists. The fastest feasible time (cables that only
# pull, from rest to rest) is a little longer: 1.270 s.
INFEASIBLE = (PATH1[0], PATH1[1], 0.8, 1.0)


@pytest.mark.slow
def test_a_move_too_fast_for_the_speed_limit_is_infeasible():
    start, goal, tf, v_max = INFEASIBLE
    robot = cbp.RobotParameters(max_speed=v_max)
    result = cbp.plan(start, goal, tf, mode='fixed', robot=robot, time_budget=20.0)
    assert not result.success and result.status == 'infeasible'
    assert result.counterweights is None
    assert 'cable 2 would need a speed of' in result.message
    assert 'max_speed = 1 m/s' in result.message and ' at t = ' in result.message
    lower = np.max(np.abs(np.linalg.norm(np.asarray(goal) - robot.P, axis=1)
                          - np.linalg.norm(np.asarray(start) - robot.P, axis=1))) / v_max
    fastest = result.fastest_feasible_time
    assert fastest is not None and lower < fastest < lower * 1.1
    above = cbp.plan(start, goal, fastest + 2e-3, mode='fixed', robot=robot, compare=False,
                     time_budget=20.0)
    assert above.success, f'{above.status}: {above.message}'
    assert np.max(above.max_abs_cable_speed) <= v_max + SPEED_TOL
    # ... and the planner's own bisection found it infeasible 1 ms below
    assert 'fastest feasible motion time found is' in result.message
    assert '(to 1 ms)' in result.message
    # the direct method agrees: a motion within the limits exists just above the answer
    sol = ref.solve_direct(PAPER, **ref.PAPER_ROBOT, start=start, goal=goal,
                           final_time=fastest + 5e-3, counterweights=np.zeros(3),
                           min_tension=0.0, min_height=0.0, max_speed=v_max, tol=1e-8,
                           max_iter=200)
    assert ref.limits_kept(sol), sol.message


def test_the_coarse_direct_solve_keeps_and_names_the_speed_limit():
    start, goal, tf, v_max = INFEASIBLE
    robot = cbp.RobotParameters(max_speed=v_max)
    ok = solve_coarse(robot, start, goal, 1.4, mc_fixed=np.zeros(3))
    assert ok.success, ok.message
    speeds = cable_speeds(robot.P, ok.X, ok.X_dot)
    assert np.abs(speeds).max() <= v_max + 1e-6
    assert np.abs(speeds).max() >= v_max - 1e-3
    bad = solve_coarse(robot, start, goal, tf, mc_fixed=np.zeros(3))
    assert bad.status == 'infeasible'
    assert (bad.violation.limit, bad.violation.cable) == ('max_speed', 1)
    assert abs(bad.violation.value) > v_max


@pytest.mark.parametrize('value, expected', [(0.5, (0.5,) * 3), ([0.5, 1, 2], (0.5, 1.0, 2.0)),
                                             (math.inf, (math.inf,) * 3)])
def test_max_speed_in_the_parameters(value, expected):
    config = config_from_params(flatten({'robot': {'max_speed': value}}))
    assert config.robot.max_speed == expected
    assert bool(np.isfinite(config.robot.v_max).any()) == (value != math.inf)
    assert config.robot.without_limits().max_speed == (math.inf,) * 3


@pytest.mark.parametrize('value, message', [
    (0.0, r'robot.max_speed must be from 0.001 to 1000 m/s \(or .inf: none\), got 0'),
    ([1.0, 2.0], 'max_speed must be one number or 3'),
    (float('nan'), r'robot.max_speed must be from 0.001 to 1000 m/s \(or .inf: none\), got nan')])
def test_bad_max_speed_is_a_one_line_error(value, message):
    with pytest.raises(ValueError, match=message):
        config_from_params(flatten({'robot': {'max_speed': value}}))


def test_the_node_and_the_cli_read_max_speed_from_the_parameters_file(tmp_path):
    """robot.max_speed in a parameters file: one value or one per cable, node and CLI alike."""
    planner_client = pytest.importorskip('planner_client')
    path = tmp_path / 'robot.yaml'
    path.write_text('/**:\n  ros__parameters:\n    robot:\n      max_speed: [1.5, 2.0, 2.5]\n')
    node = planner_client.NodeProcess('--params-file', str(path), '-p', 'record:=false')
    try:
        with planner_client.rclpy_context() as context:
            client = planner_client.PlannerClient(context)
            try:
                assert client.wait_ready(), node.output()
                got = client.get_parameters('robot.max_speed')
            finally:
                client.destroy()
        assert list(got['robot.max_speed']) == [1.5, 2.0, 2.5]
    finally:
        assert node.stop() == 0, node.output()
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    robot: {max_speed: -1.0}\n')
    cli = subprocess.run([planner_client.executable('cable-balance-plan'), '--start', '0.5',
                          '-0.3', '1.1', '--goal', '-0.1', '0.45', '0.3', '--final-time', '1',
                          '--config', str(bad), '--json'], capture_output=True, text=True,
                         timeout=120)
    assert cli.returncode == 2 and cli.stdout == ''
    assert cli.stderr.count('\n') == 1 and \
        'robot.max_speed must be from 0.001 to 1000 m/s (or .inf: none), got -1' in cli.stderr


def write_reference():
    """Solve every case with the oracle (and the core) and write REFERENCE_FILE."""
    cases = {}
    for name in CASES:
        cases[name] = oracle_reference(name, refine=True)
        print(name, cases[name]['objective'], flush=True)
    with open(REFERENCE_FILE, 'w') as f:
        json.dump({'note': 'written by python test/test_speed_limits.py --write-reference: '
                           'the direct oracle (direct_reference.py) with max_speed on the '
                           'seeded cases of case_table()',
                   'cases': cases}, f, indent=1, sort_keys=True)
        f.write('\n')


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=write_reference.__doc__)
    parser.add_argument('--write-reference', action='store_true', required=True)
    parser.parse_args()
    write_reference()
