"""
Plans from a moving start: X_dot(0) = v0 instead of rest, against the direct method.

A goal received while the robot moves is planned from the state it will have then: the
BVP's initial condition is X_dot(0) = v0 (eq. 29 with a start velocity). On seeded tasks
of robots with three, four and six cables, in both modes and with the default limits
(T >= 0, z >= 0), the indirect objective must equal that of the independent direct method
of direct_reference.py with the same boundary conditions to 1e-4 relative; and a start at
rest (v0 = 0) must give exactly the answer of a plan without a start velocity.

The direct method takes minutes for the six-cable cases on this kind of machine, so its
answers are stored in start_velocity_reference.json, written by
``python test/test_start_velocity.py --write-reference`` (the same `oracle_objective` as
the live check); every run re-solves the cheapest case live and compares it with the
stored answer, so the table cannot drift from the oracle unnoticed.
"""

import json
import math
import os
import sys

from cable_balance_planner import plan, RobotParameters
import direct_reference as ref
import numpy as np
import pytest

RTOL = 1e-4
BUDGET = 30.0   # accuracy is tested here, not speed
SIX = tuple((1.2 * math.cos(k * math.pi / 3), 1.2 * math.sin(k * math.pi / 3), 1.6)
            for k in range(6))
FOUR = ((1.0, 1.0, 1.6), (-1.0, 1.0, 1.6), (-1.0, -1.0, 1.6), (1.0, -1.0, 1.6))
ROBOTS = {'paper': None, 'four': FOUR, 'six': SIX}


def moving_task(anchors, seed):
    """Return a seeded (start, goal, tf, v0): ends inside the anchors' hull, |v0| <= 0.4."""
    rng = np.random.default_rng(seed)
    P = np.asarray(anchors)[:, :2]
    ends = []
    for _ in range(2):
        w = rng.dirichlet([2.0] * len(P))
        ends.append(np.append(0.6 * w @ P, rng.uniform(0.5, 1.1)))
    v0 = rng.normal(size=3)
    v0 *= rng.uniform(0.1, 0.4) / np.linalg.norm(v0)
    return tuple(ends[0]), tuple(ends[1]), float(rng.uniform(0.8, 1.8)), tuple(v0)


def robot_of(name):
    """Return the core's robot (default limits: T >= 0, z >= 0)."""
    anchors = ROBOTS[name]
    return RobotParameters() if anchors is None else RobotParameters(anchors=anchors)


def oracle(robot, start, goal, tf, v0, mode, n_intervals=60, **kwargs):
    """Solve the same task with the direct method (default limits, fixed mode: mc = 0)."""
    mc = np.zeros(robot.n_cables) if mode == 'fixed' else None
    return ref.solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                            robot.damping, robot.gravity, start, goal, tf, counterweights=mc,
                            mc_lower=0.0, mc_upper=robot.counterweight_max,
                            min_tension=robot.min_tension, min_height=robot.min_height,
                            start_velocity=v0, n_intervals=n_intervals, **kwargs)


CASES = [(name, mode, seed) for seed, name in enumerate(ROBOTS, start=11)
         for mode in ('fixed', 'balanced')]
REFERENCE_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                              'start_velocity_reference.json')


def case_name(name, mode, seed):
    """Return the key of a case in the reference file."""
    return f'{name}-{mode}-{seed}'


def core_plan(name, mode, seed):
    """Plan a case with the core (a generous budget: accuracy is tested here)."""
    robot = robot_of(name)
    start, goal, tf, v0 = moving_task(robot.P, seed)
    return plan(start, goal, tf, mode=mode, robot=robot, start_velocity=v0, compare=False,
                time_budget=BUDGET)


def oracle_objective(name, mode, seed, result):
    """
    Return the direct method's lowest feasible J of a case.

    At N = 60, refined to N = 120 and 240 (from the core's masses in balanced mode) where
    the core's plan `result` is lower by more than half the tolerance: the direct
    objective at N = 60 is above the optimum by up to ~1.5e-4 on constrained tasks.
    """
    robot = robot_of(name)
    start, goal, tf, v0 = moving_task(robot.P, seed)
    direct = oracle(robot, start, goal, tf, v0, mode)
    assert direct.success, direct.message
    J_dir = direct.objective
    masses = ({'initial_counterweights': result.counterweights} if mode == 'balanced'
              else {})
    for n_intervals in (120, 240):
        if result.objective >= J_dir * (1.0 - 0.5 * RTOL):
            break
        finer = oracle(robot, start, goal, tf, v0, mode, n_intervals, **masses)
        if finer.success and max(finer.violation.values()) <= 1e-6:
            J_dir = min(J_dir, finer.objective)
    return float(J_dir)


def stored_reference():
    """Return the stored oracle objectives, by case name."""
    with open(REFERENCE_FILE) as stream:
        return json.load(stream)


@pytest.mark.parametrize('name, mode, seed', CASES)
def test_a_moving_start_equals_the_direct_method(name, mode, seed):
    robot = robot_of(name)
    start, goal, tf, v0 = moving_task(robot.P, seed)
    result = core_plan(name, mode, seed)
    assert result.success and result.limits_feasible, result.message
    sample = result.sample(201)
    np.testing.assert_allclose(sample.X[:, 0], start, atol=1e-9)
    np.testing.assert_allclose(sample.X_dot[:, 0], v0, atol=1e-6)
    np.testing.assert_allclose(sample.X[:, -1], goal, atol=1e-6)
    np.testing.assert_allclose(sample.X_dot[:, -1], 0.0, atol=1e-6)
    np.testing.assert_allclose(result.start_velocity, v0)
    J_dir = stored_reference()[case_name(name, mode, seed)]
    assert abs(result.objective / J_dir - 1.0) < RTOL, (result.objective, J_dir)
    # a start velocity is a different problem: the rest start's optimum differs
    rest = plan(start, goal, tf, mode=mode, robot=robot, compare=False, time_budget=BUDGET)
    assert rest.success and abs(rest.objective / result.objective - 1.0) > 10 * RTOL


def test_the_stored_answers_are_the_oracles():
    """The cheapest case solved live by the direct method gives its stored answer."""
    name, mode, seed = CASES[0]
    J_dir = oracle_objective(name, mode, seed, core_plan(name, mode, seed))
    stored = stored_reference()
    assert set(stored) == {case_name(*case) for case in CASES}
    assert abs(J_dir / stored[case_name(name, mode, seed)] - 1.0) < 1e-6


def test_a_start_at_rest_is_todays_answer():
    """v0 = 0 gives the plan without a start velocity, to the last bit."""
    start, goal, tf = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
    for mode in ('balanced', 'fixed'):
        without = plan(start, goal, tf, mode=mode)
        at_rest = plan(start, goal, tf, mode=mode, start_velocity=[0.0, 0.0, 0.0])
        assert without.success and at_rest.success
        assert at_rest.objective == without.objective
        assert at_rest.objective_unbalanced == without.objective_unbalanced
        np.testing.assert_array_equal(at_rest.counterweights, without.counterweights)
        np.testing.assert_array_equal(at_rest.mesh, without.mesh)


@pytest.mark.parametrize('v0, match', [
    ((0.1, 0.2), r'start_velocity must be three numbers'),
    ((0.1, math.nan, 0.0), r'start_velocity must be finite'),
    ('fast', r'start_velocity must be three numbers'),
    ((0.0, math.inf, 0.0), r'start_velocity must be finite'),
])
def test_a_malformed_start_velocity_is_refused(v0, match):
    with pytest.raises(ValueError, match=match):
        plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, start_velocity=v0)


def test_a_start_velocity_that_no_motion_can_follow_is_infeasible():
    """
    Rise at 3 m/s from 1.2 m: a request no motion below the anchors can follow.

    Cables only pull, so it slows at g at most and would pass the anchors (0.46 m to stop):
    no motion keeps T >= 0 below them.
    """
    result = plan((0.0, 0.0, 1.2), (0.0, 0.0, 0.8), 1.0, start_velocity=(0.0, 0.0, 3.0),
                  compare=False, time_budget=BUDGET)
    assert not result.success and result.status == 'infeasible', result.message
    assert 'would need' in result.message and 'T_min = 0 N' in result.message


def write_reference():
    """Solve every case with the direct method and store the answers."""
    table = {}
    for case in CASES:
        table[case_name(*case)] = oracle_objective(*case, core_plan(*case))
        print(case_name(*case), table[case_name(*case)], flush=True)
    with open(REFERENCE_FILE, 'w') as stream:
        json.dump(table, stream, indent=1)
        stream.write('\n')


if __name__ == '__main__':
    if sys.argv[1:] != ['--write-reference']:
        sys.exit('usage: python test/test_start_velocity.py --write-reference')
    write_reference()
