"""
Converged optimality: the indirect solution against an independent direct method.

`direct_reference.solve_direct` states the model on its own and optimises a discretised
control with IPOPT; its objective belongs to a feasible motion, so it bounds the
continuous optimum from above. On the paper's paths and on seeded random paths inside the
workspace (motion times 0.3 s to 3 s, so that some counterweights sit at their bound), in
both modes, the indirect objective must equal it to 1e-4 relative and never be higher (up
to the indirect solution's own discretisation error).
"""

import time

from cable_balance_planner import plan
from cable_balance_planner.core.indirect.bvp import SolverOptions
from cable_balance_planner.core.indirect.continuation import descend_masses
from cable_balance_planner.core.indirect.pmp import CanonicalSystem
from cable_balance_planner.core.model.ends import Ends
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.model.robot_model import RobotModel
from direct_reference import solve_direct
import numpy as np
import pytest

# The paper's problem: every limit off (the constrained one: test_limits_crosscheck.py).
UNLIMITED = paper_robot().without_limits()

RTOL = 1e-4
# "Never higher" is checked on the converged indirect solution (solver tol 1e-6, objective
# error ~1e-7 relative; at the default tol 1e-4 nearly balanced motions with J ~ 1e-4 are
# only good to ~3e-5): a higher objective would mean a non-optimal stationary point or a
# wrong active set.
CONVERGED_TOL = 1e-6
HIGHER_TOL = 1e-6


def random_paths(seed=2024, count=10):
    """Return `count` seeded (start, goal, tf) inside the paper robot's workspace."""
    rng = np.random.default_rng(seed)
    P = paper_robot().P[:, :2]
    paths = []
    for tf in np.exp(np.linspace(np.log(0.3), np.log(3.0), count)):
        ends = [np.append(0.8 * rng.dirichlet([2.0] * 3) @ P, rng.uniform(0.25, 1.25))
                for _ in range(2)]
        paths.append((tuple(ends[0]), tuple(ends[1]), float(tf)))
    return paths


PATHS = {'path1': ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0),
         'path2': ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0),
         **{f'random{k}': path for k, path in enumerate(random_paths())}}


@pytest.mark.parametrize('mode', ['balanced', 'fixed'])
@pytest.mark.parametrize('name', PATHS)
def test_indirect_equals_direct(name, mode):
    start, goal, tf = PATHS[name]
    robot = paper_robot()
    indirect = plan(start, goal, tf, mode=mode, robot=UNLIMITED, compare=False)
    assert indirect.success, f'{indirect.status}: {indirect.message}'
    converged = plan(start, goal, tf, mode=mode, robot=UNLIMITED, compare=False,
                     tol=CONVERGED_TOL)
    assert converged.success, f'{converged.status}: {converged.message}'
    direct = solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                          robot.damping, robot.gravity, start, goal, tf,
                          counterweights=np.zeros(3) if mode == 'fixed' else None,
                          mc_lower=0.0, mc_upper=robot.counterweight_max)
    assert direct.success, direct.message
    J_ind, J_conv, J_dir = indirect.objective, converged.objective, direct.objective
    assert abs(J_ind / J_dir - 1.0) < RTOL, (J_ind, J_dir)
    assert abs(J_conv / J_dir - 1.0) < RTOL, (J_conv, J_dir)
    assert J_conv <= J_dir * (1.0 + HIGHER_TOL), (J_conv, J_dir)
    assert indirect.active_bounds == converged.active_bounds
    if mode == 'balanced':
        np.testing.assert_allclose(indirect.counterweights, direct.counterweights, atol=2e-3)


def test_the_random_paths_exercise_the_counterweight_bounds():
    active = [plan(*path, robot=UNLIMITED, compare=False).active_bounds
              for path in random_paths()]
    assert sum(1 for bounds in active if bounds) >= 2, active


# A long, slow move whose optimal masses (2.73, 2.36, 4.14 kg) are far from those that suit
# the minimum-jerk guess (1.84, 1.52, 3.11 kg): the simultaneous BVP from the guess does not
# converge, the descent in the masses (continuation.descend_masses) does.
HARD_BALANCED = ((-0.26031525, -0.09398052, 0.72634329), (-0.05445652, 0.55203704, 1.28713642),
                 2.3605913859796286)


def test_hard_balanced_task_reaches_the_direct_optimum():
    robot = paper_robot()
    result = plan(*HARD_BALANCED, robot=UNLIMITED, compare=False)
    assert result.success, f'{result.status}: {result.message}'
    direct = solve_direct(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                          robot.damping, robot.gravity, *HARD_BALANCED)
    assert abs(result.objective / direct.objective - 1.0) < RTOL
    np.testing.assert_allclose(result.counterweights, direct.counterweights, atol=2e-3)


def test_descent_in_the_masses_alone_finds_the_paper_optimum():
    robot = paper_robot()
    start, goal, tf = PATHS['path1']
    result = descend_masses(CanonicalSystem(robot), RobotModel(robot),
                            Ends(np.array(start), np.array(goal)), tf, SolverOptions(),
                            time.perf_counter() + 10.0, np.inf, 600)
    assert result.status == 'success'
    np.testing.assert_allclose(result.mc, [0.9420, 0.0908, 2.0961], atol=1e-3)
