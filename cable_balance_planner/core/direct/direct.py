"""
Coarse direct solution of the optimal-control problem: guess, feasibility and minimum time.

The indirect method (`bvp.py`) is precise and fast where it converges, but its basin of
convergence is small. This module solves the same problem - minimise J = integral tau^T tau
(eq. 32) between rest points, in fixed or balanced mode, with the robot's tension, torque and
floor limits - by a direct method with few intervals and IPOPT's globalisation, so that it
converges from a minimum-jerk guess where the indirect method does not. Its result is

- a guess for the indirect method: states, co-states estimated from the multipliers of the
  discretised dynamics, mu and the masses (`CoarseSolution.state` gives y in the layout of
  `pmp.py`);
- a feasibility test: when no motion within the limits exists, a least-violation solve
  names the worst violation (limit, cable, time, value);
- a minimum-time estimate (`fastest_coarse_time`).

Discretisation: trapezoidal collocation on a uniform mesh in normalised time s = t / tf,
with X, W = tf X_dot, B = tf^2 X_ddot and tau at the nodes and the equation of motion
M_t X_ddot + N_t + G_t = -J^T tau (eq. 18) imposed implicitly at every node. Trapezoidal
rather than Hermite-Simpson because its KKT conditions are a consistent discretisation of
the co-state equations: the multiplier of the defect of interval k is, up to sign and
scale, the co-state at the interval's midpoint, with no extra algebra and no oscillation;
its O(h^2) error in J (0.2-0.7 % with 30 intervals on the paper's paths, a few per cent
on slow balanced moves whose J is small; it falls 4x per doubling of `intervals`) is what
a guess needs, and the indirect solver makes the result exact. The limits hold at the
nodes: T_min <= T_i <= T_max with T from eq. (15), |tau_i| <= tau_max_i,
z >= min_height and |L_dot_i| <= v_max_i (L_dot = J X_dot, eq. 3). The motion always stays
below the lowest anchor (by the workspace margin): the model holds below the pulleys only,
while the paper's equations would let a cheaper motion pass above them.

With limits, a task that does not converge within a few iterations goes to a
least-violation (elastic) solve of the same problem, which is always feasible: it
minimises the largest violation of each limit (one slack per limit for the whole motion,
so the answer is the smallest relaxation of the limit that would make the task possible,
not a spike that a sum of violations would concentrate on one node). A violation left
means 'infeasible', and its worst point is reported; no violation means its point is a
feasible point from which the original NLP converges.

Each NLP is built once per (number of cables, intervals, free or fixed time, tension rows
or not, elastic or not, speed rows or not) and cached; everything task-specific (start,
goal, tf, the robot's parameters theta, the limit values, the fixed masses) enters as NLP
parameters or bounds, so that a solve costs only IPOPT's iterations.
"""


from dataclasses import dataclass
import math
import time

import numpy as np

from .request import lowered_guess, minimum_jerk_guess, Request
from .solution import CoarseSolution, FastestTime
from .transcription import build_nlp, cached_solver, trapezoid_weights
from ..deadline import expired
from ..indirect.guess import best_counterweights, minimum_jerk


# Largest limit violation (in units of the scales below) that still counts as feasible in
# the least-violation solve.
FEASIBILITY_TOL = 1e-5
# Weight of J in the least-violation solve, relative to J at its start: small, so that
# the largest violations are minimised first (the objective is their sum plus this weight
# times J / J_start).
ELASTIC_COST_WEIGHT = 1e-3
# Iterations of the first attempt of a task with limits before the least-violation solve
# takes over.
PROBE_ITERATIONS = 25
# Iterations of the first minimum-time attempt (from the minimum-jerk motion) before the
# check at a long motion time takes over.
MINIMUM_TIME_PROBE_ITERATIONS = 120
# IPOPT return statuses that mean "no feasible point was found".
_INFEASIBLE = ('Infeasible_Problem_Detected',)
_CONVERGED = ('Solve_Succeeded', 'Solved_To_Acceptable_Level')


@dataclass
class _Run:
    """One IPOPT run."""

    x: np.ndarray
    lam_g: np.ndarray
    f: float
    status: str
    iterations: int
    p: np.ndarray = None

    @property
    def converged(self):
        return self.status in _CONVERGED


def _run(task, key, x0, p, bounds, deadline, max_iter, tol, warm=False):
    """Call IPOPT on structure `key` from x0 (`warm`: near a solution); return a _Run."""
    if deadline is not None and expired(deadline):
        return _Run(x0, np.zeros(build_nlp(*key)[0].n_g), math.nan, 'time_limit', 0, p)
    solver, callback, lock = cached_solver(key, float(tol), bool(warm))
    lbx, ubx, lbg, ubg = bounds
    with lock:                      # one IPOPT memory per cached solver: one call at a time
        callback.arm(deadline, int(max_iter))
        try:
            out = solver(x0=np.clip(x0, lbx, ubx), p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        finally:
            reason = callback.reason
            callback.arm(None, None)
        stats = solver.stats()
    status = stats['return_status']
    if status == 'User_Requested_Stop':
        status = reason or status
    x = np.array(out['x']).ravel()
    if not np.all(np.isfinite(x)):
        status = 'not_finite'
    return _Run(x, np.array(out['lam_g']).ravel(), float(out['f']), status,
                int(stats.get('iter_count', 0)), np.asarray(p, dtype=float))


def _solution(task, key, run, tf, status, message):
    """Build a CoarseSolution from an IPOPT run of a fixed-time NLP."""
    lay, _, dg_dmc = build_nlp(*key)
    X, V, A, tau, mc = task.unpack(lay, run.x, tf)
    t = np.linspace(0.0, tf, lay.m)
    w = trapezoid_weights(lay.m) * tf
    J = float(np.sum(w * np.sum(tau ** 2, axis=0)))
    # the objective is weight J / J_s (+ slacks), so dJ = (J_s / weight) d(objective)
    J_s = tf * task.tau_s ** 2 / (run.p[-1] if lay.elastic else 1.0)
    # co-states at the interval midpoints: psi = dJ/dx = -J_scale lam of the defect rows
    lam = run.lam_g[:lay.i_motion].reshape(lay.N, 6).T
    mid = np.vstack([-J_s * lam[0:3], -J_s * tf * lam[3:6]])
    nodes = np.empty((6, lay.m))
    nodes[:, 1:-1] = 0.5 * (mid[:, 1:] + mid[:, :-1])
    nodes[:, 0] = 1.5 * mid[:, 0] - 0.5 * mid[:, 1]
    nodes[:, -1] = 1.5 * mid[:, -1] - 0.5 * mid[:, -2]
    # mu: the rows holding mc contribute lam dg/dmc per node; their sum is dJ/dmc
    rows = lay.row_nodes()
    contrib = J_s * np.array(dg_dmc(run.x, run.p)) * run.lam_g[:, None]
    per_node = np.zeros((lay.m, task.n))
    np.add.at(per_node, rows[rows >= 0], contrib[rows >= 0])
    rate = per_node.T / w                        # dH/dmc at the nodes
    mu = np.zeros((task.n, lay.m))
    mu[:, 1:] = -np.cumsum(0.5 * (rate[:, 1:] + rate[:, :-1]) * np.diff(t), axis=1)
    return CoarseSolution(status=status, message=message, t=t, X=X, X_dot=V, X_ddot=A,
                          tau=tau, mc=mc, objective=J, psi_1=nodes[0:3], psi_2=nodes[3:6],
                          mu=mu, iterations=run.iterations)


def _mass_start(task, tf, mc_guess):
    """Start masses of a solve: mc_fixed, mc_guess, or the best ones for minimum jerk."""
    if not task.balanced:
        return task.mc_fixed
    if mc_guess is not None:
        mc = np.asarray(mc_guess, dtype=float).reshape(task.n)
        return np.clip(mc, *task.mc_bounds())
    if task.robot.counterweight_max <= 0.0:
        return np.zeros(task.n)      # every mass held at 0 (lsq_linear needs lo < hi)
    t = np.linspace(0.0, tf, 31)
    mc, _ = best_counterweights(task.model, *minimum_jerk(task.start, task.goal, tf, t,
                                                          task.start_velocity), t,
                                task.robot.counterweight_max)
    return mc


def _guess_tuple(guess):
    """Return (t, X, X_dot, X_ddot, tau) and masses (or None) of a user guess."""
    if isinstance(guess, CoarseSolution):
        return (guess.t, guess.X, guess.X_dot, guess.X_ddot, guess.tau), guess.mc
    try:
        t, X, V, A, tau = guess
    except (TypeError, ValueError):
        raise ValueError('guess must be a CoarseSolution or a tuple (t, X, X_dot, X_ddot, '
                         'tau)') from None
    return (t, X, V, A, tau), None


def solve_coarse(robot, start, goal, final_time, *, mc_fixed=None, intervals=30, guess=None,
                 limits=True, max_iter=300, tol=1e-6, time_limit=None, mc_guess=None,
                 start_velocity=None):
    """
    Solve the optimal-control problem coarsely by trapezoidal collocation and IPOPT.

    Minimises J = integral_0^tf tau^T tau dt (eq. 32) between rest at `start` and rest at
    `goal` in time `final_time`, with the counterweights fixed (`mc_fixed`) or optimised
    within 0 <= mc <= counterweight_max (balanced mode, `mc_fixed` None), and, when
    `limits`, T_min <= T_i <= T_max (eq. 15), |tau_i| <= tau_max_i, z >= min_height and
    |L_dot_i| <= v_max_i at the nodes.

    Attempts, until one converges: from `guess` (default: the minimum-jerk motion with
    inverse-dynamics torques; a given guess is first tried as a warm start, which keeps
    IPOPT in its basin, then cold), then from two lowered paths. With limits, an attempt
    that does not converge within `PROBE_ITERATIONS` iterations hands over to a
    least-violation (elastic: the largest violation of each limit minimised) solve from its
    last iterate: a violation left means 'infeasible' (the worst one is named); none gives
    a feasible point from which the original NLP is solved (warm, then cold).

    Parameters
    ----------
    robot : RobotParameters
        The robot, with its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m (not checked against the workspace: `plan` does that).
    final_time : float
        Motion time tf, s.
    mc_fixed : array_like, shape (n,), optional
        Fixed counterweights, kg (fixed mode); None: balanced mode.
    intervals : int
        Number of collocation intervals (the mesh has intervals + 1 nodes).
    guess : CoarseSolution or tuple (t, X, X_dot, X_ddot, tau), optional
        Initial motion (any mesh; interpolated linearly).
    limits : bool
        Enforce the robot's limits (False: the unconstrained problem of the paper).
    max_iter : int
        IPOPT iterations per attempt.
    tol : float
        IPOPT tolerance.
    time_limit : float, optional
        Wall-clock seconds for the whole call.
    mc_guess : array_like, shape (n,), optional
        Start masses of the balanced mode (default: the best masses for the guess's motion,
        or those of a CoarseSolution guess).
    start_velocity : array_like, shape (3,), optional
        X_dot(0), m/s (default: rest).

    Returns
    -------
    CoarseSolution

    Raises
    ------
    ValueError
        For malformed arguments.

    """
    t_start = time.perf_counter()
    tf = float(final_time)
    if not math.isfinite(tf) or tf <= 0.0:
        raise ValueError(f'final_time must be finite and > 0 s, got {final_time}')
    task = Request(robot, start, goal, mc_fixed, intervals, limits, start_velocity)
    deadline = None if time_limit is None else t_start + float(time_limit)
    result = _solve(task, tf, guess, mc_guess, max_iter, tol, deadline)
    result.solve_time_ms = (time.perf_counter() - t_start) * 1e3
    return result


def _solve(task, tf, guess, mc_guess, max_iter, tol, deadline):
    """
    Run the attempts of `solve_coarse`.

    Without limits: from the guess, then from the lowered paths. With limits: from the guess
    with at most `PROBE_ITERATIONS` iterations (a feasible task converges in far fewer;
    IPOPT's own detection of infeasibility takes hundreds of expensive restoration
    iterations), then the least-violation solve, which is always feasible and converges
    reliably: it either leaves a violation (infeasible) or is itself the constrained optimum
    (an exact penalty), which the original NLP then polishes from there.
    """
    key = task.key()
    lay = build_nlp(*key)[0]
    p = np.concatenate([task.theta, [tf]])
    bounds = task.bounds(lay, tf=tf)
    if guess is not None:
        motion, guess_mc = _guess_tuple(guess)
        mc0 = _mass_start(task, tf, mc_guess if mc_guess is not None else guess_mc)
    else:
        mc0 = _mass_start(task, tf, mc_guess)
        motion = minimum_jerk_guess(task, tf, mc0, lay.m)
    log = {'attempts': [], 'iterations': 0}

    def attempt(name, run_key, x0, bnds, iterations=max_iter, warm=False, params=p):
        run = _run(task, run_key, x0, params, bnds, deadline, iterations, tol, warm)
        log['iterations'] += run.iterations
        log['attempts'].append(f'{name}: {run.status}')
        return run

    def finish(run_key, run, status, message):
        out = _solution(task, run_key, run, tf, status,
                        f'{message} ({"; ".join(log["attempts"])})')
        out.attempts, out.iterations = log['attempts'], log['iterations']
        return out

    starts = [('guess', lambda: motion, guess is not None)]
    if guess is not None:
        starts.append(('guess, cold start', lambda: motion, False))
    z_low = max(task.z_min, 0.0) + 0.1
    top = min(task.start[2], task.goal[2])
    for fraction in (0.5, 1.0):
        depth = fraction * (top - z_low)
        if depth > 0.05:
            starts.append((f'lowered path ({depth:.2f} m)',
                           lambda d=depth: lowered_guess(task, tf, mc0, lay.m, d), False))
    first = None
    for name, make_motion, warm in starts:
        x0 = task.pack(lay, make_motion(), mc0, tf)
        cap = min(max_iter, PROBE_ITERATIONS) if task.has_limits else max_iter
        run = attempt(name, key, x0, bounds, cap, warm)
        if run.converged:
            return finish(key, run, 'success', 'converged')
        first = first or run
        if run.status == 'time_limit':
            return finish(key, first, 'failed', 'no convergence within the time limit')
        if not task.has_limits:
            continue
        # the least-violation solve decides, from the last iterate if it is usable
        key_e = task.key(elastic=True)
        lay_e = build_nlp(*key_e)[0]
        x_e = np.zeros(lay_e.n_x)
        x_e[:lay.i_slack] = run.x[:lay.i_slack] if run.status != 'not_finite' else x0
        tau_n = x_e[:lay.n_traj].reshape(lay.m, lay.per_node)[:, 9:]
        cost = float(np.sum(trapezoid_weights(lay.m) * np.sum(tau_n ** 2, axis=1)))
        weight = ELASTIC_COST_WEIGHT / max(cost, 1e-6)
        elastic = attempt('least violation', key_e, x_e, task.bounds(lay_e, tf=tf),
                          params=np.append(p, weight))
        if not elastic.converged:
            if elastic.status == 'time_limit':
                return finish(key, first, 'failed', 'no convergence within the time limit')
            continue
        X, V, A, tau, mc = task.unpack(lay_e, elastic.x, tf)
        size, worst = task.worst_violation(np.linspace(0.0, tf, lay.m), X, V, A, tau, mc)
        if size > FEASIBILITY_TOL:
            out = finish(key_e, elastic, 'infeasible', worst.message())
            out.message, out.violation = worst.message(), worst
            return out
        for warm in (True, False):
            polish = attempt('from the least-violation point' + ('' if warm else ', cold'),
                             key, elastic.x[:lay.i_slack], bounds, warm=warm)
            if polish.converged:
                return finish(key, polish, 'success', 'converged')
        return finish(key_e, elastic, 'failed', 'a motion within the limits exists (the '
                      'least-violation solve found one) but IPOPT did not converge from it')
    return finish(key, first, 'failed', 'IPOPT did not converge')


def mass_starts(robot, start, goal, final_time, count=3, seed=0):
    """
    Return start masses for `solve_coarse_multistart`, shape (k, n).

    In order: the best masses for the minimum-jerk motion (least squares, as the default
    start of `solve_coarse`), all zero, all at ``counterweight_max`` (or, if unbounded,
    twice the largest least-squares mass and at least the end-effector mass), then
    seeded random masses within those bounds, `count` in all.
    """
    task = Request(robot, start, goal, None, 2, False)
    lsq = _mass_start(task, float(final_time), None)
    upper = robot.counterweight_max
    if not math.isfinite(upper):
        upper = max(2.0 * float(np.max(lsq)), robot.mass)
    out = [lsq, np.zeros(robot.n_cables), np.full(robot.n_cables, upper)]
    rng = np.random.default_rng(seed)
    while len(out) < count:
        out.append(rng.uniform(0.0, upper, robot.n_cables))
    unique = []
    for mc in out[:count]:
        if not any(np.allclose(mc, u) for u in unique):
            unique.append(mc)
    return np.array(unique)


def solve_coarse_multistart(robot, start, goal, final_time, *, starts=3, time_limit=None,
                            **options):
    """
    Balanced-mode `solve_coarse` from several start masses, keeping the lowest J.

    J(mc) has several local minima for slow moves and for more than three cables; a few
    starts (`mass_starts`) find the better basins.

    Parameters
    ----------
    robot : RobotParameters
        The robot, with its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m.
    final_time : float
        Motion time tf, s.
    starts : int or array_like, shape (k, n)
        Number of starts from `mass_starts`, or the start masses themselves.
    time_limit : float, optional
        Wall-clock seconds for all starts together.
    **options
        Further keywords of `solve_coarse` (intervals, limits, max_iter, tol, guess).

    Returns
    -------
    CoarseSolution
        The successful solution of lowest J (else the first result); ``attempts`` lists
        every start with its J, ``solutions`` holds every successful one (in the order of
        the starts), ``iterations`` and ``solve_time_ms`` cover all starts.

    """
    t_start = time.perf_counter()
    if 'mc_fixed' in options or 'mc_guess' in options:
        raise ValueError('solve_coarse_multistart is for the balanced mode: it sets the '
                         'start masses itself')
    if np.ndim(starts) == 0:
        masses = mass_starts(robot, start, goal, final_time, int(starts))
    else:
        masses = np.asarray(starts, dtype=float).reshape(-1, robot.n_cables)
    deadline = None if time_limit is None else t_start + float(time_limit)
    best, first, log, iterations, solutions = None, None, [], 0, []
    for mc in masses:
        remaining = None if deadline is None else deadline - time.perf_counter()
        if remaining is not None and remaining <= 0.0:
            log.append(f'start {np.round(mc, 3).tolist()}: skipped (time limit)')
            continue
        result = solve_coarse(robot, start, goal, final_time, mc_guess=mc,
                              time_limit=remaining, **options)
        iterations += result.iterations
        log.append(f'start {np.round(mc, 3).tolist()}: {result.status}, '
                   f'J = {result.objective:.6g}')
        first = first or result
        if result.success:
            solutions.append(result)
            if best is None or result.objective < best.objective:
                best = result
    out = best or first
    out.attempts, out.iterations, out.solutions = log, iterations, solutions
    out.solve_time_ms = (time.perf_counter() - t_start) * 1e3
    return out


def fastest_coarse_time(robot, start, goal, *, mc_fixed=None, intervals=30, max_iter=300,
                        tol=1e-6, time_limit=None, final_time_guess=None, check=True):
    """
    Coarse fastest feasible motion time: a minimum-time NLP with the robot's limits.

    The same collocation, constraints and limits as `solve_coarse`, with tf a decision
    variable; the objective is tf (1 + 1e-4 J / (r m g)^2), the small second term making
    the torques unique. Only a finite min_tension, max_torque or max_speed bounds the motion
    time (without them cables may push or pull without bound); else the status is
    'unbounded'.
    If the NLP does not converge from the minimum-jerk motion within 120 iterations (a
    feasible task takes 20-70), `solve_coarse` at a long
    motion time (10 times the guess, at least 10 s) either shows that no motion time
    keeps the limits ('infeasible') or gives a feasible start for a second attempt. The
    result is then checked with `solve_coarse` at tf (1 + 1e-3).

    Parameters
    ----------
    robot : RobotParameters
        The robot and its limits.
    start, goal : array_like, shape (3,)
        Rest positions, m.
    mc_fixed : array_like, shape (n,), optional
        Fixed counterweights, kg; None: balanced mode (masses optimised as well).
    intervals : int
        Collocation intervals.
    max_iter : int
        IPOPT iterations per attempt.
    tol : float
        IPOPT tolerance.
    time_limit : float, optional
        Wall-clock seconds for the whole call.
    final_time_guess : float, optional
        Start value of tf (default from the distance d: 2 sqrt(2 d / g) + 0.2 s).
    check : bool
        Confirm the result by `solve_coarse` at 1.001 tf (its result is ``solution``).

    Returns
    -------
    FastestTime

    """
    t_start = time.perf_counter()
    task = Request(robot, start, goal, mc_fixed, intervals, True)
    deadline = None if time_limit is None else t_start + float(time_limit)
    log = {'iterations': 0}

    def done(status, message, tf=math.nan, solution=None):
        return FastestTime(status, message, tf, solution, log['iterations'],
                           (time.perf_counter() - t_start) * 1e3)

    def remaining():
        return None if deadline is None else max(deadline - time.perf_counter(), 0.0)

    if not (math.isfinite(task.t_min) or np.any(np.isfinite(task.tau_max))
            or task.speed_rows):
        return done('unbounded', 'none of min_tension, max_torque and max_speed is finite: '
                    'the motion time is not bounded below')
    distance = float(np.linalg.norm(task.goal - task.start))
    tf_ref = float(final_time_guess) if final_time_guess else (
        2.0 * math.sqrt(2.0 * distance / robot.gravity) + 0.2)
    key = task.key(free_time=True)
    lay = build_nlp(*key)[0]

    def minimum_time(guess, mc, tf_guess, iterations):
        x0 = task.pack(lay, guess, mc, tf_guess, tf_guess)
        p = np.concatenate([task.theta, [tf_guess]])
        run = _run(task, key, x0, p, task.bounds(lay), deadline, iterations, tol)
        log['iterations'] += run.iterations
        return run, tf_guess

    mc0 = _mass_start(task, tf_ref, None)
    run, tf_ref = minimum_time(minimum_jerk_guess(task, tf_ref, mc0, lay.m), mc0, tf_ref,
                               min(max_iter, MINIMUM_TIME_PROBE_ITERATIONS))
    if not run.converged and run.status != 'time_limit':
        tf_long = max(10.0 * tf_ref, 10.0)
        slow = solve_coarse(robot, start, goal, tf_long, mc_fixed=mc_fixed,
                            intervals=intervals, tol=tol, time_limit=remaining())
        log['iterations'] += slow.iterations
        if slow.status == 'infeasible':
            return done('infeasible', f'no motion time keeps the limits: even in '
                        f'{tf_long:g} s {slow.message}', solution=slow)
        if slow.success:
            run, tf_ref = minimum_time((slow.t, slow.X, slow.X_dot, slow.X_ddot, slow.tau),
                                       slow.mc, tf_long, max_iter)
    if not run.converged:
        reason = 'time limit' if run.status == 'time_limit' else run.status
        return done('failed', f'the minimum-time NLP did not converge ({reason})')
    tf = float(run.x[lay.i_tf] * tf_ref)
    if not check:
        return done('success', 'converged', tf)
    X, V, A, tau, mc = task.unpack(lay, run.x, tf)
    t = np.linspace(0.0, tf, lay.m)
    factor = 1.001
    solution = solve_coarse(robot, start, goal, tf * factor, mc_fixed=mc_fixed,
                            intervals=intervals, tol=tol,
                            guess=(t * factor, X, V / factor, A / factor ** 2, tau),
                            mc_guess=None if mc_fixed is not None else mc,
                            time_limit=remaining())
    log['iterations'] += solution.iterations
    if not solution.success:
        return done('failed', f'the minimum-time solution {tf:.4g} s did not check: '
                    f'solve_coarse at {tf * factor:.4g} s gave {solution.status} '
                    f'({solution.message})', tf, solution)
    return done('success', 'converged', tf, solution)
