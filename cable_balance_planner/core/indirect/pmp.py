"""
Pontryagin minimum principle for optimal balancing, eqs. (19)-(37).

The performance index is the control effort, eq. (32)::

    J = integral_0^tf  tau^T tau  dt

With the state x = [X, X_dot] (eqs. 19, 30) and the co-states psi = [psi_1, psi_2], the
Hamiltonian is, eqs. (21), (22), (33)::

    H = tau^T tau + psi_1^T X_dot + psi_2^T M_t^{-1} (-J^T tau - N_t - G_t)

H_tau = 0 gives the control law, eq. (27)::

    tau = 1/2 J M_t^{-1} psi_2            (M_t symmetric; minimum-norm torques for n > 3)

and with it the boundary value problem in y = [X, X_dot, psi_1, psi_2, mu] (eqs. 24-26,
31, 34, 36)::

    X'     = X_dot
    X_dot' = M_t^{-1} (-J^T tau - N_t - G_t)
    psi_1' = -dH/dX
    psi_2' = -dH/dX_dot
    mu'    = -dH/dmc

with the counterweights mc as constant unknown parameters. Because mu(0) = 0, mu(tf) =
-dJ/dmc: the boundary condition mu(tf) = 0 (eq. 37) makes J stationary in mc, and for a mass
held at a bound mu(tf) is the sensitivity that the KKT check of the active set reads.

==========  ============  ============================================================
symbol      rows of y     meaning
==========  ============  ============================================================
X           0:3           end-effector position (x_1..x_3 in eq. 30)
X_dot       3:6           end-effector velocity (x_4..x_6)
psi_1       6:9           co-states of X (x_7..x_9)
psi_2       9:12          co-states of X_dot (x_10..x_12)
mu          12:12+n       auxiliary states of the counterweights (x_13..x_15 for n = 3)
==========  ============  ============================================================
"""

from functools import lru_cache

import casadi as ca

from ..model import codegen, dynamics
from ..model.batch import BatchedFunction
from ..model.codegen import compile_functions
from ..model.dynamics import (cable_jacobian, cable_lengths, cable_tensions, forward_dynamics,
                              inertia_matrix, jacobian_rate, pulley_angles, robot_theta,
                              symbolic_robot)
from ..model.robot_model import column

# Number of rows of y before mu: X, X_dot, psi_1, psi_2.
N_CORE = 12


def split_state(y):
    """Split y into X, X_dot, psi_1, psi_2, mu (works for symbols and arrays)."""
    return y[0:3], y[3:6], y[6:9], y[9:12], y[12:]


def hamiltonian(y, tau, mc, robot):
    """Hamiltonian H(y, tau, mc), eq. (33)."""
    X, X_dot, psi_1, psi_2, _ = split_state(y)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    return ca.sumsqr(tau) + ca.dot(psi_1, X_dot) + ca.dot(psi_2, X_ddot)


def optimal_torques(y, mc, robot):
    """Control law tau = 1/2 J M_t^{-1} psi_2 from H_tau = 0, eqs. (27), (35)."""
    X, _, _, psi_2, _ = split_state(y)
    J = cable_jacobian(X, robot)
    return 0.5 * J @ ca.solve(inertia_matrix(X, mc, robot), psi_2)


def canonical_rhs(y, mc, robot):
    """
    Right-hand side f(y, mc) of the state, co-state and mu equations, eqs. (24)-(26).

    The partial derivatives of H are taken at fixed tau and the control law is substituted
    afterwards, which equals differentiating the reduced Hamiltonian since H_tau = 0.
    """
    n = robot.n_cables
    X, X_dot, _, _, _ = split_state(y)
    tau = ca.SX.sym('tau', n)
    H = hamiltonian(y, tau, mc, robot)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    f = ca.vertcat(X_dot, X_ddot, -ca.gradient(H, X), -ca.gradient(H, X_dot),
                   -ca.gradient(H, mc))
    return ca.substitute(f, tau, optimal_torques(y, mc, robot))


# Names of the compiled functions of `_canonical_functions`.
FUNCTION_NAMES = ('f', 'f_jac', 'tau', 'psi_2', 'H', 'trajectory')


@lru_cache(maxsize=None)
def _canonical_functions(n):
    """Compiled functions for n cables (loaded from the cache without rebuilding them)."""
    return compile_functions(lambda: _build_canonical_functions(n), f'cbp_canonical_{n}',
                             names=FUNCTION_NAMES,
                             key_files=[__file__, dynamics.__file__, codegen.__file__])


@lru_cache(maxsize=None)
def _batched_functions(n):
    """Return the functions of `_canonical_functions`, evaluated at all nodes per call."""
    shared = {'psi_2': (False, False, True, True), 'H': (False, False, True, True)}
    return {name: BatchedFunction(f, shared.get(name, (False, True, True)))
            for name, f in _canonical_functions(n).items()}


def _build_canonical_functions(n):
    robot, theta = symbolic_robot(n)
    n_y = N_CORE + n
    y, mc = ca.SX.sym('y', n_y), ca.SX.sym('mc', n)
    X, tau = ca.SX.sym('X', 3), ca.SX.sym('tau', n)
    f = canonical_rhs(y, mc, robot)
    J = cable_jacobian(X, robot)
    H = hamiltonian(y, tau, mc, robot)
    functions = [
        ca.Function('f', [y, mc, theta], [f]),
        ca.Function('f_jac', [y, mc, theta], [ca.jacobian(f, y), ca.jacobian(f, mc)]),
        ca.Function('tau', [y, mc, theta], [optimal_torques(y, mc, robot)]),
        ca.Function('psi_2', [X, tau, mc, theta],
                    [2.0 * inertia_matrix(X, mc, robot) @ ca.solve(J.T @ J, J.T @ tau)]),
        ca.Function('H', [y, tau, mc, theta], [H, ca.gradient(H, tau)]),
        ca.Function('trajectory', [y, mc, theta], trajectory_outputs(y, mc, robot)),
    ]
    return functions


def trajectory_outputs(y, mc, robot):
    """
    Return what a sampled trajectory holds at state y, beyond X and X_dot.

    X_ddot from the dynamics under the optimal torques (eq. 31), tau (eq. 27), the cable
    lengths L and rates L_dot, L_ddot (eqs. 2-4, 7), the pulley angles beta (eq. 5) and the
    cable tensions T (eq. 15): one function, so that sampling is one call.
    """
    X, X_dot, _, _, _ = split_state(y)
    tau = optimal_torques(y, mc, robot)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    J = cable_jacobian(X, robot)
    L_ddot = jacobian_rate(X, X_dot, robot) @ X_dot + J @ X_ddot
    return [X_ddot, tau, cable_lengths(X, robot), J @ X_dot, L_ddot, pulley_angles(X, robot),
            cable_tensions(X, X_dot, X_ddot, tau, mc, robot)]


class CanonicalSystem:
    """
    The BVP right-hand side and its exact Jacobians for one robot, vectorised over nodes.

    Parameters
    ----------
    robot : RobotParameters

    Notes
    -----
    ``fun(y, mc)`` returns f, shape (n_y, m); ``fun_jac(y, mc)`` returns df_dy, shape
    (n_y, n_y, m), and df_dmc, shape (n_y, n_c, m), where n_y = 12 + n_c. All come from the
    single CasADi expression of `canonical_rhs`, differentiated by automatic differentiation.

    """

    def __init__(self, robot):
        self.robot = robot
        self.n_cables = robot.n_cables
        self.n_y = N_CORE + robot.n_cables
        self.theta = robot_theta(robot)
        self._fns = _batched_functions(robot.n_cables)

    def __reduce__(self):
        """Pickle as the robot: the compiled functions are loaded again where it arrives."""
        return CanonicalSystem, (self.robot,)

    def fun(self, y, mc):
        """f(y, mc), ndarray shape (n_y, m), eqs. (24)-(26)."""
        return self._fns['f'].columns(y, column(mc), self.theta)[0]

    def fun_jac(self, y, mc):
        """df_dy, shape (n_y, n_y, m), and df_dmc, shape (n_y, n_c, m)."""
        df_dy, df_dmc = self._fns['f_jac'](y, column(mc), self.theta)
        return df_dy.transpose(1, 2, 0), df_dmc.transpose(1, 2, 0)

    def torques(self, y, mc):
        """Optimal torques tau, shape (n_c, m), eq. (27)."""
        return self._fns['tau'].columns(y, column(mc), self.theta)[0]

    def costates_from_torques(self, X, tau, mc):
        """psi_2 = 2 M_t (J^T J)^{-1} J^T tau, the inverse of eq. (27), shape (3, m)."""
        return self._fns['psi_2'].columns(X, tau, column(mc), self.theta)[0]

    def trajectory(self, y, mc):
        """
        Return X_ddot (3, m), tau, L, L_dot, L_ddot, beta, T (each (n_c, m)) at states y.

        See `trajectory_outputs`.
        """
        return tuple(self._fns['trajectory'].columns(y, column(mc), self.theta))

    def hamiltonian(self, y, tau, mc):
        """H, shape (1, m), and H_tau, shape (n_c, m), eq. (33), for arbitrary torques."""
        return tuple(self._fns['H'].columns(y, tau, column(mc), self.theta))
