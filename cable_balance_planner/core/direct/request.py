"""
One request of the coarse direct method: its numbers, its bounds and its first guesses.

`Request` holds the robot numbers, boundary points (with the start velocity), the limits
and the bounds of an NLP (`transcription.nlp`); the minimum-jerk motion and lowered paths
are its first guesses.
"""


import math

import numpy as np

from .solution import Violation
from ..indirect.guess import minimum_jerk
from ..model.dynamics import robot_theta
from ..model.robot import WORKSPACE_MARGIN
from ..model.robot_model import RobotModel


class Request:
    """One request: robot numbers, boundary points, limits and the bounds of an NLP."""

    def __init__(self, robot, start, goal, mc_fixed, intervals, limits, start_velocity=None):
        self.robot, self.n = robot, robot.n_cables
        self.model = RobotModel(robot)
        self.start = point(start, 'start')
        self.goal = point(goal, 'goal')
        self.start_velocity = (np.zeros(3) if start_velocity is None
                               else point(start_velocity, 'start_velocity'))
        self.mc_fixed = None
        if mc_fixed is not None:
            mc = np.asarray(mc_fixed, dtype=float).reshape(-1)
            if mc.shape != (self.n,) or not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
                raise ValueError(f'mc_fixed must be {self.n} finite masses >= 0 kg, got '
                                 f'{np.asarray(mc_fixed).tolist()}')
            self.mc_fixed = mc
        if isinstance(intervals, bool) or int(intervals) != intervals or intervals < 2:
            raise ValueError(f'intervals must be an integer >= 2, got {intervals}')
        self.intervals = int(intervals)
        self.theta = robot_theta(robot).ravel()
        self.tau_s = robot.pulley_radius * robot.mass * robot.gravity
        self.force_s = robot.mass * robot.gravity
        # the model holds below the anchors: the motion keeps the workspace margin to them
        self.z_top = float(np.min(robot.P[:, 2])) - WORKSPACE_MARGIN
        if limits:
            self.t_min, self.t_max = robot.min_tension, robot.max_tension
            self.tau_max, self.z_min = robot.tau_max, robot.min_height
            self.v_max = robot.v_max
        else:
            self.t_min, self.t_max = -math.inf, math.inf
            self.tau_max, self.z_min = np.full(self.n, math.inf), -math.inf
            self.v_max = np.full(self.n, math.inf)
        self.tension_rows = bool(math.isfinite(self.t_min) or math.isfinite(self.t_max))
        self.speed_rows = bool(np.any(np.isfinite(self.v_max)))
        self.has_limits = bool(self.tension_rows or np.any(np.isfinite(self.tau_max))
                               or math.isfinite(self.z_min) or self.speed_rows)

    @property
    def balanced(self):
        return self.mc_fixed is None

    def mc_bounds(self):
        if self.mc_fixed is not None:
            return self.mc_fixed, self.mc_fixed
        return np.zeros(self.n), np.full(self.n, self.robot.counterweight_max)

    def key(self, free_time=False, elastic=False):
        return (self.n, self.intervals, free_time, self.tension_rows and not elastic, elastic,
                self.speed_rows)

    def bounds(self, lay, relaxed=False, tf=None):
        """
        Return lbx, ubx, lbg, ubg of the NLP of layout `lay` (relaxed: no limits).

        `tf`: the motion time of a fixed-time NLP, whose scaled start velocity tf v_0 is a
        bound; a free-time NLP starts at rest.
        """
        n, m = self.n, lay.m
        if tf is None and np.any(self.start_velocity):
            raise ValueError('a free-time coarse solve starts at rest (no start velocity)')
        lbx, ubx = np.full(lay.n_x, -np.inf), np.full(lay.n_x, np.inf)
        soft = relaxed or lay.elastic
        tau_lim = np.full(n, np.inf) if soft else self.tau_max / self.tau_s
        for k in range(m):
            sX, _, _, sT = lay.node(k)
            lbx[sT], ubx[sT] = -tau_lim, tau_lim
            lbx[sX.start + 2] = -np.inf if soft else self.z_min
            ubx[sX.start + 2] = self.z_top
        for k, point in ((0, self.start), (m - 1, self.goal)):
            sX, sW, _, _ = lay.node(k)
            lbx[sX] = ubx[sX] = point
            lbx[sW] = ubx[sW] = 0.0
        if tf is not None:
            sW = lay.node(0)[1]
            lbx[sW] = ubx[sW] = tf * self.start_velocity   # W = tf X_dot
        lbx[lay.i_mc:lay.i_mc + n], ubx[lay.i_mc:lay.i_mc + n] = self.mc_bounds()
        if lay.free_time:
            lbx[lay.i_tf], ubx[lay.i_tf] = 1e-3, 1e3
        lbx[lay.i_slack:] = 0.0
        lbg, ubg = np.zeros(lay.n_g), np.zeros(lay.n_g)
        lo, hi = lbg[lay.i_limits:], ubg[lay.i_limits:]
        inf = np.full(n, np.inf)
        v_max = inf if relaxed else self.v_max
        speed_lo, speed_hi = [], []
        if lay.elastic:
            t_lo = np.full(n, self.t_min / self.force_s)
            t_hi = np.full(n, self.t_max / self.force_s)
            tau = self.tau_max / self.tau_s
            if lay.speed_rows:
                speed_lo, speed_hi = [-v_max, -inf], [inf, v_max]
            lo[:] = np.tile(np.concatenate([t_lo, -inf, -tau, -inf, [self.z_min],
                                            *speed_lo]), m)
            hi[:] = np.tile(np.concatenate([inf, t_hi, inf, tau, [np.inf], *speed_hi]), m)
            return lbx, ubx, lbg, ubg
        if lay.speed_rows:
            speed_lo, speed_hi = [-v_max], [v_max]
        if lay.tension_rows:
            t_lo = np.full(n, -np.inf if relaxed else self.t_min / self.force_s)
            t_hi = np.full(n, np.inf if relaxed else self.t_max / self.force_s)
            speed_lo, speed_hi = [t_lo, *speed_lo], [t_hi, *speed_hi]
        if speed_lo:
            lo[:] = np.tile(np.concatenate(speed_lo), m)
            hi[:] = np.tile(np.concatenate(speed_hi), m)
        return lbx, ubx, lbg, ubg

    def pack(self, lay, guess, mc, tf, tf_ref=None):
        """Decision vector from a guess (t, X, X_dot, X_ddot, tau) on the mesh of `lay`."""
        _, X, V, A, tau = resample(guess, lay.m)
        x0 = np.zeros(lay.n_x)
        Z = np.vstack([X, tf * V, tf ** 2 * A, tau / self.tau_s])
        x0[:lay.n_traj] = Z.T.ravel()
        x0[lay.i_mc:lay.i_mc + self.n] = mc
        if lay.free_time:
            x0[lay.i_tf] = tf / tf_ref
        return x0

    def unpack(self, lay, x, tf):
        """Return the node arrays X, X_dot, X_ddot, tau and mc of a decision vector."""
        Z = x[:lay.n_traj].reshape(lay.m, lay.per_node).T
        mc = np.clip(x[lay.i_mc:lay.i_mc + self.n], *self.mc_bounds())
        return Z[0:3], Z[3:6] / tf, Z[6:9] / tf ** 2, Z[9:] * self.tau_s, mc

    def violations(self, X, V, A, tau, mc):
        """
        Limit violations at the nodes, in units of m g (tension), r m g (torque), m and m/s.

        Returns
        -------
        dict
            limit name -> ndarray (n, m) (or (1, m) for the floor), > 0 where violated.
        T, L_dot : ndarray, shape (n, m)
            Tensions and cable speeds.

        """
        T = self.model.cable_tensions(X, V, A, tau, mc)
        L_dot = self.model.kinematics(X, V, A)[1]
        with np.errstate(invalid='ignore'):
            return {'min_tension': (self.t_min - T) / self.force_s,
                    'max_tension': (T - self.t_max) / self.force_s,
                    'max_torque': (np.abs(tau) - self.tau_max[:, None]) / self.tau_s,
                    'min_height': (self.z_min - X[2:3]),
                    'max_speed': np.abs(L_dot) - self.v_max[:, None]}, T, L_dot

    def worst_violation(self, t, X, V, A, tau, mc):
        """Return (scaled size, Violation) of the largest violation at the nodes."""
        table, T, L_dot = self.violations(X, V, A, tau, mc)
        best = (-np.inf, None)
        for name, v in table.items():
            v = np.where(np.isfinite(v), v, -np.inf)
            i, k = np.unravel_index(np.argmax(v), v.shape)
            if v[i, k] > best[0]:
                if name == 'min_height':
                    item = Violation(name, None, float(t[k]), float(X[2, k]), self.z_min)
                elif name == 'max_torque':
                    item = Violation(name, int(i), float(t[k]), float(tau[i, k]),
                                     float(self.tau_max[i]))
                elif name == 'max_speed':
                    item = Violation(name, int(i), float(t[k]), float(L_dot[i, k]),
                                     float(self.v_max[i]))
                else:
                    bound = self.t_min if name == 'min_tension' else self.t_max
                    item = Violation(name, int(i), float(t[k]), float(T[i, k]), bound)
                best = (float(v[i, k]), item)
        return best


def point(value, name):
    try:
        out = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be three numbers [x, y, z]') from None
    if not np.all(np.isfinite(out)):
        raise ValueError(f'{name} must be finite')
    return out


def minimum_jerk_guess(task, tf, mc, m):
    """Minimum-jerk motion with inverse-dynamics torques at m uniform nodes."""
    t = np.linspace(0.0, tf, m)
    X, V, A = minimum_jerk(task.start, task.goal, tf, t, task.start_velocity)
    return t, X, V, A, task.model.inverse_dynamics(X, V, A, mc)


def lowered_guess(task, tf, mc, m, depth):
    """Return the minimum-jerk motion with a dip of `depth` m in z (a second start)."""
    t, X, V, A, _ = minimum_jerk_guess(task, tf, mc, m)
    s = t / tf
    # a dip with zero rate at both ends: depth * 16 s^2 (1 - s)^2
    X, V, A = X.copy(), V.copy(), A.copy()
    X[2] -= depth * 16.0 * s ** 2 * (1.0 - s) ** 2
    V[2] -= depth * 16.0 * (2 * s - 6 * s ** 2 + 4 * s ** 3) / tf
    A[2] -= depth * 16.0 * (2 - 12 * s + 12 * s ** 2) / tf ** 2
    return t, X, V, A, task.model.inverse_dynamics(X, V, A, mc)


def resample(guess, m):
    """Interpolate a guess (t, X, X_dot, X_ddot, tau) linearly onto m uniform nodes."""
    t, *arrays = guess
    t = np.asarray(t, dtype=float)
    tn = np.linspace(0.0, t[-1], m)
    if t.size == m and np.allclose(t, tn):
        return (tn, *[np.asarray(a, dtype=float) for a in arrays])
    return (tn, *[np.array([np.interp(tn, t, row) for row in np.asarray(a, dtype=float)])
                  for a in arrays])
