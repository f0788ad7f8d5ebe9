"""
Robot parameters of the spatial suspended cable robot (paper Table 1, eq. (1)).

`RobotParameters` is a frozen, validated dataclass: the one description of a robot that the
model, the solver, the CLI and the node share. `from_params` builds it from the flat
``ros__parameters`` mapping of ``config/robot.yaml``; `paper_robot` is the paper's robot.
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np

# Smallest distance (m) a planned point keeps from the workspace boundary: the sides of the
# anchors' horizontal hull and the plane of the lowest anchor.
WORKSPACE_MARGIN = 1e-3
# Largest condition number of the cable Jacobian J (eq. 3) accepted at a planned point.
MAX_JACOBIAN_CONDITION = 1e6


def triangle_anchors(a, h):
    """
    Return the paper's pulley points P1, P2, P3, eq. (1).

    Parameters
    ----------
    a : float
        Side length of the equilateral triangle, m.
    h : float
        Height of the pulleys above the origin, m.

    Returns
    -------
    ndarray, shape (3, 3)
        One anchor per row.

    """
    b = math.sqrt(a ** 2 - (a / 2.0) ** 2)
    return np.array([[-a / 2.0, -b / 3.0, h],
                     [a / 2.0, -b / 3.0, h],
                     [0.0, 2.0 * b / 3.0, h]])


def _hull_2d(points):
    """Return the convex hull of 2-D points, counter-clockwise (monotone chain)."""
    pts = sorted(map(tuple, points))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= 0.0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(reversed(pts)))


def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@dataclass(frozen=True)
class RobotParameters:
    """
    Physical parameters of an n-cable suspended robot (paper Table 1).

    Attributes
    ----------
    anchors : tuple of (float, float, float)
        Pulley points P_i, one per cable, m (eq. 1 for the paper's robot). n >= 3.
    mass : float
        End-effector mass m, kg.
    pulley_radius : float
        Pulley radius r, m.
    pulley_inertia : float
        Pulley moment of inertia j', kg m^2.
    damping : float
        Viscous damping coefficient c of a pulley, N m s.
    gravity : float
        Gravitational acceleration g along -z, m/s^2.
    counterweight_max : float
        Upper bound mc_max of each counterweight, kg (``inf``: unbounded). The lower bound is 0.
    min_tension : float
        Smallest admissible cable tension T_min, N (a cable can only pull; ``-inf``: no
        limit).
    max_tension : float
        Largest admissible cable tension T_max, N: the cables' rated load (``inf``: none).
    max_torque : float or tuple of float
        Motor saturation tau_max, N m: one value for every pulley or one per cable
        (``inf``: none). Stored as a tuple of n values.
    min_height : float
        The floor z_min, m: start, goal and the whole motion keep z >= min_height
        (``-inf``: no floor).
    max_speed : float or tuple of float
        Motor speed limit v_max, m/s of cable: |L_dot_i| <= v_max_i along the whole motion
        (the pulley turns at most v_max_i / r rad/s); one value for every cable or one per
        cable (``inf``: none). Stored as a tuple of n values.

    """

    anchors: tuple = field(default_factory=lambda: tuple(map(tuple, triangle_anchors(2.0, 1.5))))
    mass: float = 3.0
    pulley_radius: float = 0.03
    pulley_inertia: float = 0.001
    damping: float = 0.01
    gravity: float = 9.81
    counterweight_max: float = math.inf
    min_tension: float = 0.0
    max_tension: float = math.inf
    max_torque: object = math.inf
    min_height: float = 0.0
    max_speed: object = math.inf

    def __post_init__(self):
        try:
            anchors = np.array(self.anchors, dtype=float)
        except (TypeError, ValueError):
            raise ValueError('anchors must be a list of [x, y, z] points') from None
        if anchors.ndim != 2 or anchors.shape[1] != 3 or anchors.shape[0] < 3:
            raise ValueError(
                f'anchors must have shape (n, 3) with n >= 3, got {anchors.shape}')
        if not np.all(np.isfinite(anchors)):
            raise ValueError('anchors must be finite')
        object.__setattr__(self, 'anchors', tuple(tuple(float(v) for v in p) for p in anchors))
        for name, positive in (('mass', True), ('pulley_radius', True), ('gravity', True),
                               ('pulley_inertia', False), ('damping', False)):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0.0 or (positive and value == 0.0):
                relation = '> 0' if positive else '>= 0'
                raise ValueError(f'{name} must be finite and {relation}, got {value}')
            object.__setattr__(self, name, value)
        mc_max = float(self.counterweight_max)
        if math.isnan(mc_max) or mc_max < 0.0:
            raise ValueError(f'counterweight_max must be >= 0 (inf: unbounded), got {mc_max}')
        object.__setattr__(self, 'counterweight_max', mc_max)
        self._check_limits(anchors)
        if len(_hull_2d(anchors[:, :2])) < 3:
            raise ValueError('anchors must not be collinear seen from above')

    def _check_limits(self, anchors):
        """Validate and normalise the limits (tensions, torques, floor, speeds)."""
        n = anchors.shape[0]
        low, high = float(self.min_tension), float(self.max_tension)
        if math.isnan(low) or low == math.inf:
            raise ValueError(f'min_tension must be a number of N or -inf, got {low}')
        if math.isnan(high) or high <= low:
            raise ValueError(f'max_tension must be > min_tension ({low:g} N) or inf, '
                             f'got {high}')
        try:
            tau_max = np.broadcast_to(np.array(self.max_torque, dtype=float), (n,))
        except (TypeError, ValueError):
            raise ValueError(f'max_torque must be one number or {n} numbers (N m), got '
                             f'{self.max_torque!r}') from None
        if np.any(np.isnan(tau_max)) or np.any(tau_max <= 0.0):
            raise ValueError(f'max_torque must be > 0 N m (inf: none), got '
                             f'{np.asarray(self.max_torque).tolist()}')
        floor = float(self.min_height)
        z_top = float(np.min(anchors[:, 2]))
        if math.isnan(floor) or floor >= z_top - WORKSPACE_MARGIN:
            raise ValueError(f'min_height must be below the lowest anchor height {z_top:g} m '
                             f'(-inf: no floor), got {floor}')
        object.__setattr__(self, 'min_tension', low)
        object.__setattr__(self, 'max_tension', high)
        object.__setattr__(self, 'max_torque', tuple(float(v) for v in tau_max))
        object.__setattr__(self, 'min_height', floor)
        try:
            v_max = np.broadcast_to(np.array(self.max_speed, dtype=float), (n,))
        except (TypeError, ValueError):
            raise ValueError(f'max_speed must be one number or {n} numbers (m/s), got '
                             f'{self.max_speed!r}') from None
        if np.any(np.isnan(v_max)) or np.any(v_max <= 0.0):
            raise ValueError(f'max_speed must be > 0 m/s (inf: none), got '
                             f'{np.asarray(self.max_speed).tolist()}')
        object.__setattr__(self, 'max_speed', tuple(float(v) for v in v_max))

    @property
    def tau_max(self):
        """Motor saturation of each pulley, ndarray shape (n,), N m."""
        return np.array(self.max_torque)

    @property
    def v_max(self):
        """Speed limit of each cable, ndarray shape (n,), m/s."""
        return np.array(self.max_speed)

    @property
    def has_limits(self):
        """Whether any tension, torque, floor or speed limit is finite."""
        return bool(math.isfinite(self.min_tension) or math.isfinite(self.max_tension)
                    or np.any(np.isfinite(self.tau_max)) or math.isfinite(self.min_height)
                    or np.any(np.isfinite(self.v_max)))

    def without_limits(self):
        """Return the same robot with every tension, torque, floor and speed limit off."""
        return replace(self, min_tension=-math.inf, max_tension=math.inf,
                       max_torque=math.inf, min_height=-math.inf, max_speed=math.inf)

    @property
    def n_cables(self):
        """Return the number of cables n."""
        return len(self.anchors)

    @property
    def P(self):
        """Anchor points P_i, ndarray shape (n, 3) (eq. 1)."""
        return np.array(self.anchors)

    @property
    def L0(self):
        """Return the initial cable lengths L0_i = ||P_i||, ndarray shape (n,) (eq. 5)."""
        return np.linalg.norm(self.P, axis=1)

    @property
    def workspace_top(self):
        """Return the highest z of the workspace, m: below the lowest anchor (the model's)."""
        return float(np.min(self.P[:, 2])) - WORKSPACE_MARGIN

    def check_position(self, X, name='position'):
        """
        Return X as a float array if it is a reachable end-effector position.

        A reachable point lies strictly inside the anchors' horizontal convex hull, strictly
        below the lowest anchor, not below the floor ``min_height``, and has a
        well-conditioned Jacobian J (eq. 3).

        Raises
        ------
        ValueError
            With a message naming `name` and what is wrong.

        """
        try:
            X = np.array(X, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be three numbers [x, y, z]') from None
        if X.shape != (3,):
            raise ValueError(f'{name} must be three numbers [x, y, z], got shape {X.shape}')
        if not np.all(np.isfinite(X)):
            raise ValueError(f'{name} must be finite, got {_fmt(X)}')
        z_top = float(np.min(self.P[:, 2]))
        if X[2] > z_top - WORKSPACE_MARGIN:
            raise ValueError(
                f'{name} {_fmt(X)} is outside the workspace: z = {X[2]:g} m must be below '
                f'the lowest anchor height {z_top:g} m')
        if X[2] < self.min_height:
            raise ValueError(
                f'{name} {_fmt(X)} is outside the workspace: z = {X[2]:g} m is below the '
                f'floor min_height = {self.min_height:g} m')
        hull = _hull_2d(self.P[:, :2])
        edges = np.roll(hull, -1, axis=0) - hull
        outward = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        outward /= np.linalg.norm(outward, axis=1, keepdims=True)
        distance = np.min(np.sum((hull - X[:2]) * outward, axis=1))
        if distance < WORKSPACE_MARGIN:
            raise ValueError(
                f'{name} {_fmt(X)} is outside the workspace: (x, y) must lie inside the '
                f"anchors' horizontal hull")
        D = X - self.P
        J = D / np.linalg.norm(D, axis=1, keepdims=True)
        if np.linalg.cond(J) > MAX_JACOBIAN_CONDITION:
            raise ValueError(f'{name} {_fmt(X)} is singular: the cable Jacobian loses rank')
        return X


def _fmt(X):
    return '(' + ', '.join(f'{v:g}' for v in X) + ')'


def paper_robot():
    """Return the robot of the paper's Table 1 (anchors from eq. (1) with a = 2 m, h = 1.5 m)."""
    return RobotParameters()
