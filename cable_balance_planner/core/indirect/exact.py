"""
The exact constrained solve: the active-set control law, the mesh refined at its switches.

With the exact control law of `limits.ConstrainedSystem` (``exact=True``) the right-hand
side of the BVP is continuous but has kinks where a limit becomes active or inactive.
solve_bvp's collocation is of fourth order only on smooth intervals: an interval with a
kink inside halves its residual per mesh refinement, one node at a time. `solve_exact`
therefore solves twice: at a loose tolerance, which finds the arcs in one or two Newton
iterations, then, from that solution, on a mesh with graded nodes around each switching
time found on dense samples (`refine_at_switches`), at the requested tolerance. A loose
solution that passes through states where the limits contradict each other (no torques
keep them all) is not polished: there the law is the barrier's, f jumps, and the final
solve would only pile up nodes at the jump.
"""

from dataclasses import replace

import numpy as np

from .bvp import active_set
from .limits import ConstrainedSystem
from ..limit_check import dense_times, VIOLATION_TOL

# Tolerance of the first, arc-finding solve (solve_bvp's relative residual).
LOOSE_TOL = 3e-2
# Nodes added on either side of a switching time, at these fractions of the smallest mesh
# interval (a kink then lies in an interval that is small whichever way it moves).
GRADING = (0.3, 0.1, 0.03, 0.01, 0.003)
# Samples per mesh interval that find the switches, and per interval of these samples that
# locate each (`switching_times`).
SEARCH_POINTS = 8
SWITCH_POINTS = 32


def switching_times(system, bvp):
    """
    Return the times where the exact law's active set changes along a solution, shape (k,).

    Found between consecutive samples (`SEARCH_POINTS` per mesh interval) with different
    active sets, then located to 1 / `SWITCH_POINTS` of that sample interval by the samples
    in it: a switching time off by h / 32 leaves the kink of the next solve in a graded
    interval too wide for the tolerance (one more mesh iteration, which costs as much as
    the solve). An arc shorter than a sample interval may go unseen: its kinks then cost
    mesh iterations, not accuracy.
    """
    t = dense_times(bvp.sol.x, SEARCH_POINTS)
    active = system.active_limits(bvp.sol.sol(t), bvp.mc)
    changed = np.flatnonzero(np.any(active[1:] != active[:-1], axis=1))
    if changed.size == 0:
        return np.zeros(0)
    # each bracket [t_c, t_c+1] sampled at its ends and SWITCH_POINTS - 1 points inside
    s = np.arange(SWITCH_POINTS + 1) / SWITCH_POINTS
    fine = t[changed, None] + (t[changed + 1] - t[changed])[:, None] * s
    inner = system.active_limits(bvp.sol.sol(fine[:, 1:-1].ravel()), bvp.mc)
    inner = inner.reshape(changed.size, SWITCH_POINTS - 1, -1)
    sets = np.concatenate([active[changed, None], inner, active[changed + 1, None]], axis=1)
    bracket, j = np.nonzero(np.any(sets[:, 1:] != sets[:, :-1], axis=2))
    return 0.5 * (fine[bracket, j] + fine[bracket, j + 1])


def refine_at_switches(system, bvp):
    """Return the mesh of `bvp` with `GRADING` nodes around each of its switching times."""
    mesh = bvp.sol.x
    switches = switching_times(system, bvp)
    if switches.size == 0:
        return mesh
    h = np.min(np.diff(mesh))
    offsets = np.concatenate([[0.0], GRADING, -np.asarray(GRADING)]) * h
    extra = (switches[:, None] + offsets).ravel()
    extra = extra[(extra > mesh[0]) & (extra < mesh[-1])]
    return np.unique(np.concatenate([mesh, extra]))


def state_limits_hold(robot, bvp, system):
    """
    Whether the state limits hold (to `VIOLATION_TOL`) on the dense samples of a solution.

    z >= min_height and |L_dot_i| <= v_max_i: the exact law keeps their mixed forms, which
    keep them from a start within them.
    """
    floor, speed = np.isfinite(robot.min_height), np.any(np.isfinite(robot.v_max))
    if not (floor or speed):
        return True
    y = bvp.sol.sol(dense_times(bvp.sol.x))
    if floor and np.min(y[2]) < robot.min_height - VIOLATION_TOL:
        return False
    if speed:
        L_dot = system.trajectory(y, bvp.mc)[3]
        if np.any(np.abs(L_dot) > robot.v_max[:, None] + VIOLATION_TOL):
            return False
    return True


def solve_exact(robot, ends, t, y, mc, free, options, deadline, *, balanced,
                mc_max, max_nodes, weight, delta):
    """
    Solve the BVP with the exact law of the limits from a guess.

    Parameters
    ----------
    robot : RobotParameters
        With at least one finite limit.
    ends : Ends
        Boundary conditions of the move (start, start velocity, goal).
    t : ndarray, shape (m,)
        Mesh of the guess.
    y : ndarray, shape (12 + n, m)
        Guess.
    mc : ndarray, shape (n,)
        Counterweights of the guess.
    free : ndarray of bool, shape (n,)
        Free masses (balanced mode).
    options : SolverOptions
        Tolerances and mesh limits.
    deadline : float
        time.perf_counter() value at which to give up.
    balanced : bool
        Balanced mode (masses unknown, with their bounds).
    mc_max : float
        Upper counterweight bound, kg.
    max_nodes : int
        Mesh limit.
    weight, delta : float
        Barrier weight and delta of the law where the limits have no KKT point.

    Returns
    -------
    BVPSolution, ConstrainedSystem

    """
    system = ConstrainedSystem(robot, weight, delta, exact=True, final_time=t[-1])

    def solve(t, y, mc, free, opts):
        return active_set(system, ends, t, y, mc, free, opts, deadline,
                          balanced=balanced, mc_max=mc_max, max_nodes=max_nodes)

    if options.tol >= LOOSE_TOL:
        return solve(t, y, mc, free, options), system
    loose = solve(t, y, mc, free, replace(options, tol=LOOSE_TOL))
    if loose.status != 'success':
        return loose, system
    samples = loose.sol.sol(dense_times(loose.sol.x, SEARCH_POINTS))
    if np.any(system.contradicting(samples, loose.mc)):
        # f jumps where the law falls back to the barrier: the final solve would refine
        # the mesh at the jump until max_nodes (seconds); the barrier continuation, whose
        # law is smooth, takes the task instead
        loose.status = 'limits'
        loose.message = ('the loose solution passes through states where no torques keep '
                         'every limit (the exact law is not continuous there)')
        return loose, system
    mesh = refine_at_switches(system, loose)
    result = solve(mesh, loose.sol.sol(mesh), loose.mc, loose.free, options)
    result.iterations += loose.iterations
    return result, system
