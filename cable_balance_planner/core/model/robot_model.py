"""
Numerical, vectorised evaluation of the robot model of `dynamics.py`.

Every method takes arrays with one column per time node and returns arrays of the same
layout (scipy's ``(n, m)`` convention). The CasADi functions are built and compiled once per
number of cables and shared by all robots with that number; a robot's numbers enter as its
parameter vector theta.
"""

from functools import lru_cache

import casadi as ca
import numpy as np

from . import codegen, dynamics
from .codegen import compile_functions
from .dynamics import (cable_jacobian, cable_lengths, cable_tensions, forward_dynamics,
                       generalized_force, jacobian_rate, minimum_norm_torques, pulley_angles,
                       robot_theta, symbolic_robot)


# Names of the compiled functions of `_model_functions`.
FUNCTION_NAMES = ('kinematics', 'inverse_dynamics', 'inverse_dynamics_mc', 'forward_dynamics',
                  'cable_tensions')


@lru_cache(maxsize=None)
def _model_functions(n):
    """Compiled functions for n cables (loaded from the cache without rebuilding them)."""
    return compile_functions(lambda: _build_model_functions(n), f'cbp_model_{n}',
                             names=FUNCTION_NAMES,
                             key_files=[__file__, dynamics.__file__, codegen.__file__])


def _build_model_functions(n):
    robot, theta = symbolic_robot(n)
    X, X_dot, X_ddot = ca.SX.sym('X', 3), ca.SX.sym('X_dot', 3), ca.SX.sym('X_ddot', 3)
    tau, mc = ca.SX.sym('tau', n), ca.SX.sym('mc', n)
    J = cable_jacobian(X, robot)
    tau_id = minimum_norm_torques(J, generalized_force(X, X_dot, X_ddot, mc, robot))
    functions = [
        ca.Function('kinematics', [X, X_dot, X_ddot, theta],
                    [cable_lengths(X, robot), J @ X_dot,
                     jacobian_rate(X, X_dot, robot) @ X_dot + J @ X_ddot,
                     pulley_angles(X, robot)]),
        ca.Function('inverse_dynamics', [X, X_dot, X_ddot, mc, theta], [tau_id]),
        ca.Function('inverse_dynamics_mc', [X, X_dot, X_ddot, mc, theta],
                    [ca.jacobian(tau_id, mc)]),
        ca.Function('forward_dynamics', [X, X_dot, tau, mc, theta],
                    [forward_dynamics(X, X_dot, tau, mc, robot)]),
        ca.Function('cable_tensions', [X, X_dot, X_ddot, tau, mc, theta],
                    [cable_tensions(X, X_dot, X_ddot, tau, mc, robot)]),
    ]
    return functions


def column(v):
    """Return a constant vector as a float column, shape (len, 1), for a mapped call."""
    return np.asarray(v, dtype=float).reshape(-1, 1)


class RobotModel:
    """
    Kinematics and dynamics of one robot, evaluated over time nodes.

    Parameters
    ----------
    robot : RobotParameters

    """

    def __init__(self, robot):
        self.robot = robot
        self.theta = robot_theta(robot)
        self._fns = _model_functions(robot.n_cables)

    def kinematics(self, X, X_dot, X_ddot):
        """Cable lengths L (eq. 2), L_dot, L_ddot and pulley angles beta (eq. 5), each (n, m)."""
        out = self._fns['kinematics'](X, X_dot, X_ddot, self.theta)
        return tuple(np.array(v) for v in out)

    def inverse_dynamics(self, X, X_dot, X_ddot, mc):
        """Minimum-norm torques tau (n, m) that produce the motion, eq. (18)."""
        return np.array(self._fns['inverse_dynamics'](X, X_dot, X_ddot, column(mc),
                                                      self.theta))

    def inverse_dynamics_mc(self, X, X_dot, X_ddot, mc):
        """Return dtau/dmc, ndarray shape (n, n, m); tau is affine in mc."""
        m, n = np.shape(X)[1], self.robot.n_cables
        out = np.array(self._fns['inverse_dynamics_mc'](X, X_dot, X_ddot, column(mc),
                                                        self.theta))
        return out.reshape(n, m, n).transpose(0, 2, 1)

    def forward_dynamics(self, X, X_dot, tau, mc):
        """Accelerations X_ddot (3, m) under torques tau, eq. (20)."""
        return np.array(self._fns['forward_dynamics'](X, X_dot, tau, column(mc), self.theta))

    def cable_tensions(self, X, X_dot, X_ddot, tau, mc):
        """Cable tensions T (n, m), eq. (15)."""
        return np.array(self._fns['cable_tensions'](X, X_dot, X_ddot, tau, column(mc),
                                                    self.theta))
