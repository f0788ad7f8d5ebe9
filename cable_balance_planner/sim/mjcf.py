"""
MJCF of the suspended cable robot, generated from `RobotParameters`.

The MuJoCo model of the paper's robot (eqs. 1-18), one cable per anchor P_i:

- the end effector, a point mass m on three slide joints ``x``, ``y``, ``z`` (qpos = X);
- per cable i a pulley: hinge ``pulley_i`` at P_i with damping c, its angle beta_i (eq. 5);
- per cable i the counterweight mc_i: a body on a vertical slide ``counterweight_i`` below
  P_i (the cable passes over the pulley and hangs down to it, so it rises by dL_i when
  the end-effector side pays out dL_i: z_i = const + L_i - L0_i, eq. 7);
- per cable i the cable: a spatial tendon ``cable_i`` end effector -> P_i -> counterweight,
  ``limited`` to at most its length, so it only pulls; its limit force is the tension T_i
  (eq. 15);
- the pulley rolls the cable without slip: a joint equality beta_i = -s_i / r ties the
  counterweight's slide s_i to the pulley angle, so the cable length on the end-effector
  side is L_i = L0_i - r beta_i (eq. 5) whenever the cable is taut.

With both constraints active the motion of pulley i is one degree of freedom with inertia
j' + mc_i r^2, damping c, the motor torque tau_i, the cable's pull -r T_i and the
counterweight's weight r mc_i g: eq. (13), j' beta_ddot = tau - r T - c beta_dot +
r mc (g + z_ddot). MuJoCo needs positive inertia on both sides of the joint equality, so
the pulley inertia j' is shared: half on the hinge, half reflected through the radius onto
the slide as a mass j' / (2 r^2) whose weight MuJoCo's gravity compensation (``gravcomp``)
cancels; the pair's inertia is exactly j' + mc_i r^2 and its weight exactly mc_i g (a
counterweight of 0 kg needs no special case). A robot with j' = 0 gets
`MIN_PULLEY_INERTIA` instead.

The constraints are MuJoCo's soft constraints made stiff (`SOLREF`, `SOLIMP`): a cable
stretches ~1e-8 m at the paper's loads, and the equality is written pulley-first so that
MuJoCo weighs it by the pulley's inertia (the other order makes it ~1e3 times softer).
Integration is MuJoCo's RK4 (the implicit Euler integrators drift ~1e-4 m over a
1 s motion at the same time step).
"""

import mujoco
import numpy as np

# Physics time step, s.
TIMESTEP = 0.001
# Soft-constraint parameters of the cables and the pulley-slide couplings: time constant
# (s, MuJoCo's smallest safe value is 2 time steps) and damping ratio; impedance near 1
# (MuJoCo's maximum 0.9999) so that the constraint is nearly hard.
SOLREF_TIMECONST_STEPS = 2.0
SOLREF_DAMPRATIO = 1.0
SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
# Pulley inertia used when the robot's j' is 0, kg m^2 (MuJoCo needs an inertia).
MIN_PULLEY_INERTIA = 1e-6
# Mass of the end effector's and the pulleys' rotational inertia stand-ins that carry no
# physics: the end effector is a point on three slides (its rotation is not a DOF); a
# pulley body sits on its hinge axis (its weight acts on the fixed axis).
PULLEY_BODY_MASS = 0.1
# Inertia of the bodies along their non-moving directions, kg m^2 (no physical effect).
IDLE_INERTIA = 1e-6


def counterweight_drop(robot):
    """
    Return d0_i, the height of P_i above its counterweight when X = 0, m, shape (n,).

    The paper hangs it 2b/3 below the pulley (Fig. 2); any drop gives the same dynamics
    (gravity is uniform), so the drop is chosen so the counterweight stays below its pulley
    for every cable length the robot can have: d0 = 2 x the anchors' extent + L0_i.
    """
    P = robot.P
    extent = float(np.max(np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2))
                   + np.max(np.abs(P[:, 2])))
    return 2.0 * extent + robot.L0


def cable_rest_length(robot):
    """
    Return the cables' full lengths, shape (n,), m: P_i -> end effector plus P_i -> mc_i.

    With X = 0 and beta = 0 the cable is taut: L0_i + d0_i (eq. 5 with beta_i = 0).
    """
    return robot.L0 + counterweight_drop(robot)


def load_model(robot, counterweights=None, *, timestep=TIMESTEP):
    """Return the compiled MuJoCo model of `build_mjcf` (same parameters)."""
    return mujoco.MjModel.from_xml_string(build_mjcf(robot, counterweights, timestep=timestep))


def _fmt(values):
    return ' '.join(f'{float(v):.17g}' for v in np.atleast_1d(values))


def build_mjcf(robot, counterweights=None, *, timestep=TIMESTEP):
    """
    Return the MJCF (XML text) of `robot` with the counterweights `counterweights`.

    Parameters
    ----------
    robot : RobotParameters
        The robot (any n >= 3 anchors).
    counterweights : array_like, shape (n,), optional
        Mounted masses mc_i, kg (default zeros).
    timestep : float
        Physics time step, s.

    Returns
    -------
    str

    """
    n = robot.n_cables
    mc = np.zeros(n) if counterweights is None else np.asarray(counterweights, dtype=float)
    if mc.shape != (n,) or not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
        raise ValueError(f'counterweights must be {n} finite masses >= 0 kg, got '
                         f'{np.asarray(counterweights).tolist()}')
    if not np.isfinite(timestep) or timestep <= 0.0:
        raise ValueError(f'timestep must be > 0 s, got {timestep}')
    r, c, g = robot.pulley_radius, robot.damping, robot.gravity
    j = max(robot.pulley_inertia, MIN_PULLEY_INERTIA)
    P, drop, length = robot.P, counterweight_drop(robot), cable_rest_length(robot)
    solref = _fmt([SOLREF_TIMECONST_STEPS * timestep, SOLREF_DAMPRATIO])
    solimp = _fmt(SOLIMP)
    idle = IDLE_INERTIA
    reflected = j / (2.0 * r ** 2)
    lines = [
        '<mujoco model="cable_robot">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{timestep:.17g}" gravity="0 0 {-g:.17g}" '
        'integrator="RK4" solver="Newton" iterations="50" tolerance="1e-12" '
        'jacobian="dense">',
        '    <flag contact="disable"/>',
        '  </option>',
        '  <worldbody>',
        '    <body name="end_effector">',
        '      <joint name="x" type="slide" axis="1 0 0"/>',
        '      <joint name="y" type="slide" axis="0 1 0"/>',
        '      <joint name="z" type="slide" axis="0 0 1"/>',
        f'      <inertial pos="0 0 0" mass="{robot.mass:.17g}" '
        f'diaginertia="{idle} {idle} {idle}"/>',
        '      <site name="end_effector" size="0.02"/>',
        '    </body>',
    ]
    for i in range(n):
        k = i + 1
        lines += [
            f'    <site name="anchor_{k}" pos="{_fmt(P[i])}" size="0.01"/>',
            f'    <body name="pulley_{k}" pos="{_fmt(P[i])}">',
            f'      <joint name="pulley_{k}" type="hinge" axis="1 0 0" damping="{c:.17g}"/>',
            f'      <inertial pos="0 0 0" mass="{PULLEY_BODY_MASS}" '
            f'diaginertia="{j / 2.0:.17g} {j / 4.0:.17g} {j / 4.0:.17g}"/>',
            '    </body>',
            # mc_i plus the pulley's reflected half inertia, whose weight gravcomp cancels
            f'    <body name="counterweight_{k}" '
            f'pos="{_fmt(P[i] - np.array([0.0, 0.0, drop[i]]))}" '
            f'gravcomp="{reflected / (mc[i] + reflected):.17g}">',
            f'      <joint name="counterweight_{k}" type="slide" axis="0 0 1"/>',
            f'      <inertial pos="0 0 0" mass="{mc[i] + reflected:.17g}" '
            f'diaginertia="{idle} {idle} {idle}"/>',
            f'      <site name="counterweight_{k}" size="0.01"/>',
            '    </body>',
        ]
    lines += ['  </worldbody>', '  <tendon>']
    for i in range(n):
        k = i + 1
        lines += [
            f'    <spatial name="cable_{k}" limited="true" range="0 {length[i]:.17g}" '
            f'solreflimit="{solref}" solimplimit="{solimp}">',
            '      <site site="end_effector"/>',
            f'      <site site="anchor_{k}"/>',
            f'      <site site="counterweight_{k}"/>',
            '    </spatial>',
        ]
    lines += ['  </tendon>', '  <equality>']
    for i in range(n):
        k = i + 1
        # beta_i = -s_i / r: the counterweight sinks by r when the pulley winds 1 rad (in
        # this order MuJoCo's constraint weight is the pulley's, so it is stiff in metres)
        lines.append(f'    <joint joint1="pulley_{k}" joint2="counterweight_{k}" '
                     f'polycoef="0 {-1.0 / r:.17g} 0 0 0" solref="{solref}" '
                     f'solimp="{solimp}"/>')
    lines += ['  </equality>', '  <actuator>']
    for i in range(n):
        # the motor: torque tau_i on the pulley (the driver saturates it)
        lines.append(f'    <motor name="motor_{i + 1}" joint="pulley_{i + 1}" gear="1"/>')
    lines += ['  </actuator>', '</mujoco>', '']
    return '\n'.join(lines)
