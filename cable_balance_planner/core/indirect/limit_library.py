"""
The compiled functions of the constrained system: margins, right-hand side and Jacobians.

Built once per number of cables from the margins and the augmented Hamiltonian of
`margins` (CasADi SX, generated C in the compile cache of `codegen`): the affine terms of
the control law's problem at a state (q, A, b with g = A tau + b), the state derivatives of
its KKT system, f and its Jacobians for solve_bvp, and the trajectory quantities. `load_law`
builds the one-node functions that ``law.c`` calls in one library with the exact law.
"""

from functools import lru_cache
import os
from types import SimpleNamespace

import casadi as ca

from . import margins as margins_module
from .law import compiled_law
from .margins import augmented_hamiltonian, margins, N_LIM, n_margins
from .pmp import N_CORE, split_state
from ..model import codegen, dynamics
from ..model.batch import BatchedFunction
from ..model.codegen import compile_functions
from ..model.dynamics import (cable_jacobian, cable_lengths, cable_tensions, forward_dynamics,
                              jacobian_rate, pulley_angles, symbolic_robot)

# Names of the compiled functions of `limit_functions`.
FUNCTION_NAMES = ('affine', 'kkt_jac', 'f', 'f_jac', 'f_jac_rest', 'trajectory')
# Sources whose change rebuilds the libraries.
KEY_FILES = [os.path.abspath(__file__), os.path.abspath(margins_module.__file__),
             dynamics.__file__, codegen.__file__]


def library_name(kind, n, speed):
    """Return the compile cache's name of a library: the kind, n, and the speed rows."""
    return f'cbp_{kind}_{n}' + ('_speed' if speed else '')


def load_law(n, speed=False):
    """
    Load (building it into the compile cache if needed) the compiled exact law of n cables.

    `speed`: with the speed limit's margins (`margins.n_margins`).
    """
    return compiled_law(n, bool(speed), build_law_functions, tuple(KEY_FILES))


@lru_cache(maxsize=None)
def limit_functions(n, speed=False):
    """Compiled functions of the constrained system for n cables (loaded from the cache)."""
    return compile_functions(lambda: build_limit_functions(n, speed),
                             library_name('limits', n, speed),
                             names=FUNCTION_NAMES, key_files=KEY_FILES)


@lru_cache(maxsize=None)
def batched_functions(n, speed=False):
    """Return the functions of `limit_functions`, evaluated at all nodes per call."""
    functions = limit_functions(n, speed)
    shared = {'affine': (False, True, True, True)}
    return {name: BatchedFunction(f, shared.get(name, (False,) * 3 + (True,) * 3))
            for name, f in functions.items()}


def limit_expressions(n, speed):
    """Return the inputs and expressions of the constrained system for n cables (SX)."""
    robot, theta = symbolic_robot(n)
    n_y = N_CORE + n
    y, mc, tau = ca.SX.sym('y', n_y), ca.SX.sym('mc', n), ca.SX.sym('tau', n)
    lam, lim = ca.SX.sym('lam', n_margins(n, speed)), ca.SX.sym('lim', N_LIM + 2 * n)
    X, X_dot, _, psi_2, _ = split_state(y)
    H = augmented_hamiltonian(y, tau, lam, mc, robot, lim, speed)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    g = margins(y, tau, mc, robot, lim, speed)
    # g and psi_2^T X_ddot are affine in tau: g = A tau + b, d(psi_2^T X_ddot)/dtau = q
    zero = ca.DM.zeros(n)
    A = ca.jacobian(g, tau)
    q = ca.gradient(ca.dot(psi_2, X_ddot), tau)
    return SimpleNamespace(
        robot=robot, theta=theta, y=y, mc=mc, tau=tau, lam=lam, lim=lim, H=H, g=g,
        X_ddot=X_ddot, args=[y, tau, lam, mc, theta, lim],
        affine=[ca.substitute(q, tau, zero), ca.substitute(A, tau, zero),
                ca.substitute(g, tau, zero)],
        f=ca.vertcat(X_dot, X_ddot, -ca.gradient(H, X), -ca.gradient(H, X_dot),
                     -ca.gradient(H, mc)))


def build_limit_functions(n, speed):
    """Return the CasADi functions `FUNCTION_NAMES` of the constrained system of n cables."""
    e = limit_expressions(n, speed)
    X, X_dot, _, _, _ = split_state(e.y)
    H_tau = ca.gradient(e.H, e.tau)
    J = cable_jacobian(X, e.robot)
    L_ddot = jacobian_rate(X, X_dot, e.robot) @ X_dot + J @ e.X_ddot
    functions = [
        ca.Function('affine', [e.y, e.mc, e.theta, e.lim], e.affine),
        # H_tau = 2 tau + q - A^T lam and g at fixed (tau, lam): their state derivatives
        ca.Function('kkt_jac', e.args, ca.cse([ca.jacobian(H_tau, e.y),
                                               ca.jacobian(H_tau, e.mc),
                                               ca.jacobian(e.g, e.y), ca.jacobian(e.g, e.mc)])),
        ca.Function('f', e.args, [e.f]),
        # the Jacobian of f in two functions, two translation units that compile at once
        # (24.7k and 18.5k instructions; one would be 43k, 25 s of CPU at -O1)
        ca.Function('f_jac', e.args, [ca.jacobian(e.f, e.y)]),
        ca.Function('f_jac_rest', e.args, [ca.jacobian(e.f, e.tau), ca.jacobian(e.f, e.lam),
                                           ca.jacobian(e.f, e.mc)]),
        ca.Function('trajectory', e.args,
                    [e.X_ddot, e.tau, cable_lengths(X, e.robot), J @ X_dot, L_ddot,
                     pulley_angles(X, e.robot),
                     cable_tensions(X, X_dot, e.X_ddot, e.tau, e.mc, e.robot)]),
    ]
    return functions


def build_law_functions(n, speed):
    """Return the one-node functions that `law.c` calls: the affine terms and f."""
    e = limit_expressions(n, speed)
    return [ca.Function('cbp_law_affine', [e.y, e.mc, e.theta, e.lim], e.affine),
            ca.Function('cbp_law_f', e.args, [e.f])]
