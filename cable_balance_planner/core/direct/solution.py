"""
The results of the coarse direct method.

A violation it cannot avoid, a coarse solution (with the BVP guess it gives the indirect
method) and a minimum-time estimate.
"""


from dataclasses import dataclass, field

import numpy as np


STATUSES = ('success', 'infeasible', 'failed')
_LIMIT_UNITS = {'min_tension': 'N', 'max_tension': 'N', 'max_torque': 'N m',
                'min_height': 'm', 'max_speed': 'm/s'}


@dataclass
class Violation:
    """
    The worst limit violation of the least-violation motion of an infeasible request.

    Attributes
    ----------
    limit : str
        'min_tension', 'max_tension', 'max_torque', 'min_height' or 'max_speed'.
    cable : int or None
        0-based cable index (None for the floor).
    time : float
        Time of the violation, s.
    value : float
        What the motion would need there: the tension (N), the torque (N m), the height z
        (m) or the cable speed L_dot (m/s).
    bound : float
        The limit it breaks, in the same unit.

    """

    limit: str
    cable: object
    time: float
    value: float
    bound: float

    def message(self):
        """Return a one-line description, e.g. 'cable 2 would need -3.1 N at t = 0.12 s ...'."""
        unit = _LIMIT_UNITS[self.limit]
        if self.limit == 'min_height':
            return (f'the motion would need to go down to z = {self.value:.3g} m at '
                    f't = {self.time:.3g} s with min_height = {self.bound:g} m')
        if self.limit == 'max_speed':
            return (f'cable {self.cable + 1} would need a speed of {abs(self.value):.3g} m/s '
                    f'at t = {self.time:.3g} s with max_speed = {self.bound:g} m/s')
        name = {'min_tension': 'T_min', 'max_tension': 'T_max',
                'max_torque': 'tau_max'}[self.limit]
        value = abs(self.value) if self.limit == 'max_torque' else self.value
        what = 'a torque of ' if self.limit == 'max_torque' else ''
        return (f'cable {self.cable + 1} would need {what}{value:.3g} {unit} at '
                f't = {self.time:.3g} s with {name} = {self.bound:g} {unit}')


@dataclass
class CoarseSolution:
    """
    Result of `solve_coarse`; arrays have one column per mesh node (scipy's layout).

    Attributes
    ----------
    status : str
        'success' (converged within the limits), 'infeasible' (no motion within the limits
        in this tf: the arrays hold the least-violation motion and `violation` its worst
        point) or 'failed' (IPOPT did not converge).
    message : str
    t : ndarray, shape (m,)
    X, X_dot, X_ddot : ndarray, shape (3, m)
    tau : ndarray, shape (n, m)
    mc : ndarray, shape (n,)
    objective : float
        J = integral tau^T tau dt (trapezoidal rule on the nodes), (N m)^2 s.
    psi_1, psi_2 : ndarray, shape (3, m)
        Co-state estimates (eqs. 24-25, psi = dJ/dx: the PMP co-states of `pmp.py`),
        -J_scale times the multipliers of the X and X_dot defects, which sit at the
        interval midpoints; averaged onto the nodes, extrapolated at the ends.
    mu : ndarray, shape (n, m)
        Estimate of mu(t) = -integral_0^t dH/dmc (eq. 36, with the multipliers of active
        tension limits: the augmented Hamiltonian), from the multipliers of the rows that
        hold mc; mu(tf) = -dJ/dmc of the discrete problem (to IPOPT's tolerance).
    violation : Violation or None
        Worst violation of an infeasible result.
    iterations : int
        IPOPT iterations of all solves of the call.
    solve_time_ms : float
        Wall-clock time of the whole call.
    attempts : list of str
        What was tried, in order.
    solutions : list of CoarseSolution
        `solve_coarse_multistart` only: the successful solution of every start, in order
        (the basins of J(mc) it found, each at the same resolution).

    """

    status: str
    message: str
    t: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray
    X_ddot: np.ndarray
    tau: np.ndarray
    mc: np.ndarray
    objective: float
    psi_1: np.ndarray
    psi_2: np.ndarray
    mu: np.ndarray
    violation: object = None
    iterations: int = 0
    solve_time_ms: float = 0.0
    attempts: list = field(default_factory=list)
    solutions: list = field(default_factory=list)

    @property
    def success(self):
        """Whether the status is 'success'."""
        return self.status == 'success'

    @property
    def final_time(self):
        """Motion time tf, s."""
        return float(self.t[-1])

    def state(self):
        """
        Return y = [X, X_dot, psi_1, psi_2, mu] at the nodes, the layout of `pmp.py`.

        Returns
        -------
        ndarray, shape (12 + n, m)

        """
        return np.vstack([self.X, self.X_dot, self.psi_1, self.psi_2, self.mu])


@dataclass
class FastestTime:
    """
    Result of `fastest_coarse_time`.

    Attributes
    ----------
    status : str
        'success', 'unbounded' (no finite limit: any tf is feasible), 'infeasible' (no tf
        is; e.g. a goal that cannot be held at rest within the limits) or 'failed'.
    message : str
    final_time : float
        The coarse fastest feasible tf, s (NaN unless 'success').
    solution : CoarseSolution or None
        The minimum-time motion.
    iterations : int
    solve_time_ms : float

    """

    status: str
    message: str
    final_time: float
    solution: object = None
    iterations: int = 0
    solve_time_ms: float = 0.0
