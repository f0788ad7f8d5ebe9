"""
The margins of the limits and the augmented Hamiltonian: what the constrained law keeps.

A plan must keep, along the whole motion (`RobotParameters`)::

    T_min <= T_i(X, X_dot, tau, mc) <= T_max      cable tensions, eq. (15)
    |tau_i| <= tau_max_i                          motor saturation
    z >= z_min                                    the floor (a pure state constraint)
    |L_dot_i| <= v_max_i                          motor speed (a pure state constraint)

T and X_ddot are affine in tau for a given state (eqs. 15, 20), so the first two are mixed
control-state constraints, linear in the control. The floor is of second order (z_ddot is
the first derivative of z that depends on tau), the speed of first order (L_ddot = J_dot
X_dot + J X_ddot, eq. 7, is affine in tau): both enter as mixed forms (`margins`) that
keep the state constraint and are linear in tau, so that the control law treats all of them
alike. The limit vector ``lim`` (`limit_vector`) carries the numbers of a robot into the
compiled functions (`limit_library`): the barrier weight of each kind, the deltas, the
bounds and scales, the omegas of the mixed forms, then tau_max and v_max per cable.
"""

import casadi as ca
import numpy as np

from .pmp import split_state
from ..model.dynamics import cable_jacobian, cable_tensions, forward_dynamics, jacobian_rate

# Stand-ins for a limit that is off (its barrier weight is then zero as well): bounds so far
# away that the margins are finite and their barrier terms constant.
NO_TORQUE_LIMIT = 1e12
NO_TENSION_LIMIT = 1e9
NO_FLOOR = -1e6
NO_SPEED_LIMIT = 1e6
# Layout of the limit vector `lim` of the compiled functions, before the n torque limits and
# the n speed limits: the barrier weight of each kind (0 for a limit that is off), the
# deltas, the bounds and the scales of the margins, the omegas of the mixed forms.
(LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z, LIM_DELTA_U, LIM_DELTA_X, LIM_T_MIN, LIM_T_MAX,
 LIM_Z_MIN, LIM_T_REF, LIM_Z_REF, LIM_OMEGA, LIM_W_V, LIM_V_REF, LIM_OMEGA_V) = range(15)
N_LIM = 15
# omega of the exact law's floor, 1/s: z_ddot + 2 omega z_dot + omega^2 (z - z_min) >= 0
# (`margins`) keeps z >= z_min and differs from it only while the end effector approaches
# the floor faster than omega times its height. omega = FLOOR_OMEGA_TF / tf, at most
# FLOOR_OMEGA_MAX: J within 1e-5 of the direct method with the plain bound z >= z_min on
# the tests' diving task (tf 5.1 s: 8e-7), 3e-6 above omega = 400 / tf on slow dives of
# 10-20 s, whose first solve from a coarse guess then needs 300-1000 nodes or fails.
FLOOR_OMEGA_TF = 200.0
FLOOR_OMEGA_MAX = 40.0
# omega of the speed limit's mixed form, 1/s: -L_ddot + omega (v_max - L_dot) >= 0 keeps
# L_dot <= v_max and differs from it only where the cable speeds up towards its limit
# faster than omega times the speed left (the last ~2 / omega s before a speed arc).
# omega = SPEED_OMEGA_TF / tf, at most SPEED_OMEGA_MAX.
SPEED_OMEGA_TF = 400.0
SPEED_OMEGA_MAX = 200.0
# Names of the limit kinds, in the order of `limit_kinds`.
KIND_NAMES = ('min_tension', 'max_tension', 'max_torque', 'min_height', 'max_speed')


def n_margins(n, speed):
    """
    Return the number of margins of n cables: tensions, torques, floor (2), speeds.

    The speed rows (2 n) exist only in the functions built with `speed` (robots with a
    finite max_speed): the others keep the smaller system (a quarter less work per node).
    """
    return 6 * n + 2 if speed else 4 * n + 2


def floor_row(n):
    """Index of the floor's pure state margin (the one that is no mixed limit)."""
    return 4 * n


def floor_omega(final_time):
    """Return omega of the floor's mixed form for a motion of `final_time` s, 1/s."""
    return float(min(FLOOR_OMEGA_TF / final_time, FLOOR_OMEGA_MAX))


def speed_omega(final_time):
    """Return omega of the speed limit's mixed form for a motion of `final_time` s, 1/s."""
    return float(min(SPEED_OMEGA_TF / final_time, SPEED_OMEGA_MAX))


def limit_kinds(robot):
    """
    Which limits of `robot` are finite, in the order of `KIND_NAMES`.

    Returns
    -------
    tuple of bool
        (min_tension, max_tension, max_torque, min_height, max_speed).

    """
    return (bool(np.isfinite(robot.min_tension)), bool(np.isfinite(robot.max_tension)),
            bool(np.any(np.isfinite(robot.tau_max))), bool(np.isfinite(robot.min_height)),
            bool(np.any(np.isfinite(robot.v_max))))


def limit_vector(robot, weight, delta, delta_state, final_time):
    """
    Return the limit vector `lim` of a robot, shape (N_LIM + 2 n,).

    Parameters
    ----------
    robot : RobotParameters
        Its limits.
    weight : float
        Barrier weight w of every kind that is on.
    delta, delta_state : float
        delta of the relaxed barrier of the mixed limits and of the floor.
    final_time : float
        Motion time tf, s: sets the omegas of the mixed forms.

    """
    n = robot.n_cables
    kinds = limit_kinds(robot)
    lim = np.zeros(N_LIM + 2 * n)
    lim[[LIM_W_T_MIN, LIM_W_T_MAX, LIM_W_TAU, LIM_W_Z, LIM_W_V]] = [
        weight * k for k in kinds]
    lim[[LIM_DELTA_U, LIM_DELTA_X]] = delta, delta_state
    lim[[LIM_T_MIN, LIM_T_MAX, LIM_Z_MIN]] = [
        robot.min_tension if kinds[0] else -NO_TENSION_LIMIT,
        robot.max_tension if kinds[1] else NO_TENSION_LIMIT,
        robot.min_height if kinds[3] else NO_FLOOR]
    lim[LIM_T_REF] = robot.mass * robot.gravity
    lim[LIM_Z_REF] = 1.0
    lim[LIM_V_REF] = 1.0
    lim[LIM_OMEGA] = floor_omega(final_time)
    lim[LIM_OMEGA_V] = speed_omega(final_time)
    lim[N_LIM:N_LIM + n] = np.where(np.isfinite(robot.tau_max), robot.tau_max,
                                    NO_TORQUE_LIMIT)
    lim[N_LIM + n:] = np.where(np.isfinite(robot.v_max), robot.v_max, NO_SPEED_LIMIT)
    return lim


def margins(y, tau, mc, robot, lim, speed):
    """
    Normalised margins g_k of all limits, >= 0 where a limit holds.

    Tensions are measured in units of the end effector's weight m g, torques in units of
    their limit, heights in metres, speeds in m/s: (T - T_min) / (m g), (T_max - T) /
    (m g), 1 - tau / tau_max, 1 + tau / tau_max, (z - z_min) / z_ref. A limit that is off
    has a far bound (and weight zero). The first 4 n are mixed (control-state) limits; then
    the floor, a pure state constraint (for the barrier law), and the floor as the mixed
    constraint of second order that the exact law keeps instead::

        h = (z - z_min) / z_ref,   h_ddot + 2 omega h_dot + omega^2 h >= 0   (/ omega^2)

    With e = h_dot + omega h it reads e_dot + omega e >= 0: from a start at rest above the
    floor (e(0) >= 0, h(0) >= 0), e and then h stay >= 0 at every instant. z_ddot is
    affine in tau, so the exact law treats it like the tension limits: no junction
    conditions of a pure state constraint, no barrier. Last, the speed limits as mixed
    constraints of first order (both laws keep these)::

        s = (v_max - L_dot_i) / v_ref,   s_dot + omega_v s >= 0   (/ omega_v)

    and the same for v_max + L_dot_i: s(0) > 0 at rest, so s >= 0 at every instant (only
    if `speed`).

    Returns
    -------
    casadi.SX, shape (n_margins(n, speed),)

    """
    X, X_dot, _, _, _ = split_state(y)
    n = robot.n_cables
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    T = cable_tensions(X, X_dot, X_ddot, tau, mc, robot)
    tau_max = lim[N_LIM:N_LIM + n]
    v_max = lim[N_LIM + n:N_LIM + 2 * n]
    omega, omega_v = lim[LIM_OMEGA], lim[LIM_OMEGA_V]
    h = (X[2] - lim[LIM_Z_MIN]) / lim[LIM_Z_REF]
    J = cable_jacobian(X, robot)
    L_dot = J @ X_dot
    L_ddot = jacobian_rate(X, X_dot, robot) @ X_dot + J @ X_ddot    # eq. (7)
    speed_up = (v_max - L_dot - L_ddot / omega_v) / lim[LIM_V_REF]
    speed_down = (v_max + L_dot + L_ddot / omega_v) / lim[LIM_V_REF]
    rows = [(T - lim[LIM_T_MIN]) / lim[LIM_T_REF], (lim[LIM_T_MAX] - T) / lim[LIM_T_REF],
            1.0 - tau / tau_max, 1.0 + tau / tau_max, h,
            h + (2.0 * X_dot[2] / omega + X_ddot[2] / omega ** 2) / lim[LIM_Z_REF]]
    return ca.vertcat(*rows, speed_up, speed_down) if speed else ca.vertcat(*rows)


def augmented_hamiltonian(y, tau, lam, mc, robot, lim, speed):
    """
    H = tau^T tau + psi_1^T X_dot + psi_2^T X_ddot - lam^T g: eq. (33) with the limits.

    lam >= 0 are the multipliers of the margins g >= 0: those of the constrained
    minimisation of H over tau (the exact law, `pdas.pdas`), or lam_k = -w phi'(g_k) of the
    barrier w sum phi(g_k) in the running cost (the barrier law, `barrier.newton`), whose
    gradients in the state are the same terms.
    """
    X, X_dot, psi_1, psi_2, _ = split_state(y)
    X_ddot = forward_dynamics(X, X_dot, tau, mc, robot)
    return (ca.sumsqr(tau) + ca.dot(psi_1, X_dot) + ca.dot(psi_2, X_ddot)
            - ca.dot(lam, margins(y, tau, mc, robot, lim, speed)))
