"""Plan results: the continuous solution, its sampling, the objective and cable tensions."""

from dataclasses import dataclass, field

import numpy as np

# Gauss-Legendre points per mesh interval for the objective, eq. (32): exact for the
# polynomial degree of the collocation solution and far below its error for tau^T tau.
QUADRATURE_POINTS = 5
# The request modes: balanced optimises the counterweights, fixed takes them as given.
MODES = ('balanced', 'fixed')


@dataclass(frozen=True)
class Trajectory:
    """
    Trajectory sampled at times t (one column per sample).

    Attributes
    ----------
    t : ndarray, shape (m,)
    X, X_dot, X_ddot : ndarray, shape (3, m)
        End-effector position, velocity and acceleration (eq. 31).
    tau : ndarray, shape (n, m)
        Pulley torques, eq. (27).
    T : ndarray, shape (n, m)
        Cable tensions, eq. (15).
    beta, beta_dot, beta_ddot : ndarray, shape (n, m)
        Pulley angles and rates, eq. (5).
    L, L_dot, L_ddot : ndarray, shape (n, m)
        Cable lengths and rates, eq. (2).

    """

    t: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray
    X_ddot: np.ndarray
    tau: np.ndarray
    T: np.ndarray
    beta: np.ndarray
    beta_dot: np.ndarray
    beta_ddot: np.ndarray
    L: np.ndarray
    L_dot: np.ndarray
    L_ddot: np.ndarray


def evaluate(system, sol, mc, t):
    """
    Evaluate the continuous solution `sol` (a callable y(t)) at times t.

    Accelerations come from the dynamics (eq. 31) at the interpolated state, torques from
    the control law (eq. 27), never from differentiating the interpolant.
    """
    t = np.asarray(t, dtype=float)
    y = sol(t)
    X_ddot, tau, L, L_dot, L_ddot, beta, T = system.trajectory(y, mc)
    r = system.robot.pulley_radius
    return Trajectory(t=t, X=y[0:3], X_dot=y[3:6], X_ddot=X_ddot, tau=tau, T=T, beta=beta,
                      beta_dot=-L_dot / r, beta_ddot=-L_ddot / r, L=L, L_dot=L_dot,
                      L_ddot=L_ddot)


def objective(system, sol, mc, mesh):
    """J = integral of tau^T tau dt, eq. (32), by Gauss-Legendre quadrature per interval."""
    xg, wg = np.polynomial.legendre.leggauss(QUADRATURE_POINTS)
    h = np.diff(mesh)
    t = (mesh[:-1, None] + 0.5 * h[:, None] * (xg + 1.0)).ravel()
    w = (0.5 * h[:, None] * wg).ravel()
    tau = system.torques(sol(t), mc)
    return float(np.sum(w * np.sum(tau ** 2, axis=0)))


def minimum_tensions(samples):
    """
    Smallest tension of each cable and when it occurs, eq. (15).

    The smallest of dense samples (`limit_check.dense_times` of the mesh: 16 per mesh
    interval) is refined by a parabola through it and its neighbours.

    Parameters
    ----------
    samples : Trajectory
        The solution evaluated at the dense times.

    Returns
    -------
    T_min, t_min : ndarray, shape (n,)

    """
    t, T = samples.t, samples.T
    k = np.argmin(T, axis=1)
    rows = np.arange(T.shape[0])
    T_min, t_min = T[rows, k], t[k]
    inner = (k > 0) & (k < t.size - 1)
    for i in rows[inner]:
        (t0, t1, t2), (f0, f1, f2) = t[k[i] - 1:k[i] + 2], T[i, k[i] - 1:k[i] + 2]
        d1, d2 = (f1 - f0) / (t1 - t0), (f2 - f1) / (t2 - t1)
        curvature = (d2 - d1) / (t2 - t0)
        if curvature > 0.0:
            tv = 0.5 * (t0 + t1) - d1 / (2.0 * curvature)
            if t0 <= tv <= t2:
                t_min[i] = tv
                T_min[i] = f0 + d1 * (tv - t0) + curvature * (tv - t0) * (tv - t1)
    return T_min, t_min


@dataclass
class PlanResult:
    """
    Result of `plan`: status, objective, counterweights and the continuous trajectory.

    Attributes
    ----------
    success : bool
    status : str
        'success' or a failure word ('time_budget', 'max_nodes', 'singular_jacobian',
        'boundary_conditions', 'diverged', 'active_set', 'infeasible', 'limits',
        'no_convergence').
    message : str
    mode : str
        'balanced' or 'fixed'.
    start, goal : ndarray, shape (3,)
    final_time : float
    start_velocity : ndarray, shape (3,)
        X_dot(0), m/s (zeros: the move starts at rest).
    objective : float
        J, eq. (32), (N m)^2 s; NaN when the solve failed.
    objective_unbalanced : float or None
        J of the same task with all counterweights zero; None if not computed.
    counterweights : ndarray, shape (n,) or None
        kg, exactly within their bounds; None when the plan failed.
    active_bounds : list of int
        Counterweights held at a bound (balanced mode).
    dJ_dmc : ndarray, shape (n,)
        Sensitivity of J to each counterweight, -mu(tf); ~0 for free balanced masses.
    min_tension, min_tension_time : ndarray, shape (n,)
        Smallest tension of each cable (N) and its time (s).
    tension_feasible : bool
        Every tension >= robot.min_tension over the whole motion.
    limits_feasible : bool
        Every limit of the robot (tensions, torques, floor, speeds) holds on a dense
        sampling.
    active_limits : list of dict
        {limit, cable, t_start, t_end}: where a limit is active.
    max_abs_torque, max_tension : ndarray, shape (n,)
        Largest |tau_i| (N m) and largest tension (N) of each cable.
    max_abs_cable_speed : ndarray, shape (n,) or None
        Largest |L_dot_i| of each cable, m/s (property: from ``limit_check``).
    constrained : bool
        True when the limits entered the control law (some limit was active).
    fastest_feasible_time : float or None
        For an infeasible request: the smallest tf within the limits, when found.
    unbalanced_status : str or None
        Status of the unbalanced comparison, when made.
    balance_gap : float or None
        Balanced mode: J / J_unb, the certified gap to the best balancing (J >= 0 for every
        set of counterweights); None until the unbalanced effort J_unb is known.
    optimality_check : dict
        What was checked before ``success`` (`pipeline.check_optimality`): ``level``
        ('extremal', 'checked', or 'objective_floor' for a balanced J within
        `Heuristics.objective_floor` of the unbalanced minimum-jerk effort), ``checks`` and
        ``replaced``.
    solve_time_ms : float
        The whole call, the comparison included.
    compare_time_ms : float
        The unbalanced comparison's part of it.
    iterations, nodes : int
        solve_bvp iterations (summed over the active set) and final mesh size.
    max_residual : float
        Largest relative collocation residual of the final mesh.
    mesh : ndarray, shape (m,)

    """

    success: bool
    status: str
    message: str
    mode: str
    start: np.ndarray
    goal: np.ndarray
    final_time: float
    robot: object
    counterweights: np.ndarray
    start_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    objective: float = float('nan')
    objective_unbalanced: object = None
    active_bounds: list = field(default_factory=list)
    dJ_dmc: np.ndarray = None
    min_tension: np.ndarray = None
    min_tension_time: np.ndarray = None
    tension_feasible: bool = False
    limits_feasible: bool = False
    active_limits: list = field(default_factory=list)
    max_abs_torque: np.ndarray = None
    max_tension: np.ndarray = None
    constrained: bool = False
    fastest_feasible_time: object = None
    unbalanced_status: object = None
    balance_gap: object = None
    optimality_check: dict = field(default_factory=dict)
    limit_check: object = field(default=None, repr=False)
    # the coarse direct solution the plan started from (the optimality check reuses it)
    coarse_solution: object = field(default=None, repr=False)
    solve_time_ms: float = 0.0
    compare_time_ms: float = 0.0
    iterations: int = 0
    nodes: int = 0
    max_residual: float = float('nan')
    mesh: np.ndarray = None
    sol: object = None
    _system: object = field(default=None, repr=False)
    # the solution at the dense times of its mesh (`outcome.result_of`) until the dense check
    # has used it (then None: it is the size of 16 trajectories of the mesh)
    _dense: object = field(default=None, repr=False)

    @property
    def has_plan(self):
        """Return whether the result carries a verified plan ('success' or 'approximate')."""
        return self.sol is not None and (self.success or self.status == 'approximate')

    @property
    def max_abs_cable_speed(self):
        """Largest |L_dot_i| of each cable on the dense check, m/s, shape (n,); or None."""
        check = self.limit_check
        return None if check is None else check.max_abs_cable_speed

    def state(self, t):
        """Continuous solution y(t) = [X, X_dot, psi_1, psi_2, mu], shape (12 + n, m)."""
        return self.sol(np.asarray(t, dtype=float))

    def evaluate(self, t):
        """Trajectory at arbitrary times t in [0, tf]."""
        if self.sol is None:
            raise RuntimeError(f'no trajectory: the plan failed ({self.status})')
        return evaluate(self._system, self.sol, self.counterweights, t)

    def sample(self, samples=101):
        """Trajectory at `samples` uniform times, t[0] = 0 and t[-1] = tf."""
        if int(samples) != samples or samples < 2:
            raise ValueError(f'samples must be an integer >= 2, got {samples}')
        return self.evaluate(np.linspace(0.0, self.final_time, int(samples)))

    def sample_rate(self, rate):
        """Trajectory sampled uniformly at about `rate` Hz (at least 2 samples, ends kept)."""
        if not np.isfinite(rate) or rate <= 0:
            raise ValueError(f'sample rate must be > 0 Hz, got {rate}')
        return self.sample(max(2, int(round(self.final_time * rate)) + 1))
