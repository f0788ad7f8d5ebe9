"""
The MuJoCo cable robot: state, one physics step, measured tensions, inverse dynamics.

`CableRobotSim` wraps the model of `mjcf.build_mjcf` and its data. Everything it returns
comes from MuJoCo: positions and rates from its joints, tensions from its cable-limit
constraint forces, inverse dynamics from its mass matrix, bias forces and constraint
Jacobians. The only kinematics typed here is the taut-cable closure used to place the
pulleys when a state is set, L_i = ||X - P_i|| and beta_i = (L0_i - L_i) / r (eqs. 2, 5).
"""

import mujoco
import numpy as np
import scipy.linalg

from .mjcf import load_model, TIMESTEP

# A cable whose measured tension is at most this is slack, N (MuJoCo's limit force is 0
# exactly when the cable is shorter than its length).
SLACK_TENSION = 1e-6
# A state that is set gets its cables this much tighter than their length, m, so that the
# cable constraints (active only once a cable is stretched) hold from the first step.
PRESTRETCH = 1e-8


def tendon_jacobian(model, data):
    """Return MuJoCo's tendon Jacobian dl/dq as a dense array, shape (ntendon, nv)."""
    dense = np.zeros((model.ntendon, model.nv))
    mujoco.mju_sparse2dense(dense, data.ten_J, model.ten_J_rownnz, model.ten_J_rowadr,
                            model.ten_J_colind)
    return dense


class CableRobotSim:
    """
    The cable robot of `robot` with counterweights `counterweights`, simulated in MuJoCo.

    Parameters
    ----------
    robot : RobotParameters
        The robot (anchors, m, r, j', c, g).
    counterweights : array_like, shape (n,), optional
        Mounted masses mc_i, kg (default zeros).
    timestep : float
        Physics time step, s.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    n : int
        Number of cables.

    """

    def __init__(self, robot, counterweights=None, *, timestep=TIMESTEP):
        self.robot = robot
        self.n = n = robot.n_cables
        self.counterweights = (np.zeros(n) if counterweights is None
                               else np.array(counterweights, dtype=float))
        self.model = load_model(robot, self.counterweights, timestep=timestep)
        self.data = mujoco.MjData(self.model)
        joint = self.model.joint
        self._ee = np.array([joint(name).dofadr[0] for name in 'xyz'])
        self._pulley = np.array([joint(f'pulley_{i + 1}').dofadr[0] for i in range(n)])
        self._slide = np.array([joint(f'counterweight_{i + 1}').dofadr[0] for i in range(n)])
        self._qpos_pulley = np.array([joint(f'pulley_{i + 1}').qposadr[0]
                                      for i in range(n)])
        self._qpos_slide = np.array([joint(f'counterweight_{i + 1}').qposadr[0]
                                     for i in range(n)])
        self._qpos_ee = np.array([joint(name).qposadr[0] for name in 'xyz'])
        self.set_state(np.zeros(3))

    @property
    def timestep(self):
        """Physics time step, s."""
        return float(self.model.opt.timestep)

    @property
    def time(self):
        """Return the simulated time, s."""
        return float(self.data.time)

    def _closure(self, X, X_dot):
        """Return beta, beta_dot of taut cables at X, X_dot (eqs. 2, 3, 5)."""
        P, r = self.robot.P, self.robot.pulley_radius
        D = X - P
        L = np.linalg.norm(D, axis=1)
        return (self.robot.L0 - L) / r, -((D / L[:, None]) @ X_dot) / r

    def _set_qpos(self, X, X_dot, beta, beta_dot):
        r = self.robot.pulley_radius
        d = self.data
        d.qpos[self._qpos_ee], d.qvel[self._ee] = X, X_dot
        d.qpos[self._qpos_pulley], d.qvel[self._pulley] = beta, beta_dot
        # the joint equality s = -r beta (mjcf.build_mjcf)
        d.qpos[self._qpos_slide], d.qvel[self._slide] = -r * beta, -r * beta_dot

    def set_state(self, X, X_dot=None, time=None):
        """
        Put the end effector at X with velocity X_dot, every cable taut.

        Parameters
        ----------
        X : array_like, shape (3,)
            Position, m.
        X_dot : array_like, shape (3,), optional
            Velocity, m/s (default rest).
        time : float, optional
            Simulated time to set, s (default unchanged).

        """
        X = np.asarray(X, dtype=float)
        X_dot = np.zeros(3) if X_dot is None else np.asarray(X_dot, dtype=float)
        if X.shape != (3,) or X_dot.shape != (3,) or not np.all(np.isfinite(X)) \
                or not np.all(np.isfinite(X_dot)):
            raise ValueError('the state needs a finite position and velocity of 3 values')
        beta, beta_dot = self._closure(X, X_dot)
        self._set_qpos(X, X_dot, beta + PRESTRETCH / self.robot.pulley_radius, beta_dot)
        self.data.ctrl[:] = 0.0
        if time is not None:
            self.data.time = float(time)
        mujoco.mj_forward(self.model, self.data)

    def step(self, tau):
        """
        Advance one time step with motor torques tau (N m, shape (n,)).

        Returns
        -------
        ndarray, shape (n,)
            The cable tensions (N) at the step's start with these torques, from MuJoCo's
            constraint forces (the integrator's later stages overwrite them).

        """
        self.data.ctrl[:] = tau
        # mj_step's two parts: the forward dynamics at the start, then the integrator
        mujoco.mj_forward(self.model, self.data)
        T = self.tensions()
        mujoco.mj_RungeKutta(self.model, self.data, 4)
        return T

    @property
    def position(self):
        """End-effector position X, m, shape (3,)."""
        return self.data.qpos[self._qpos_ee].copy()

    @property
    def velocity(self):
        """End-effector velocity X_dot, m/s, shape (3,)."""
        return self.data.qvel[self._ee].copy()

    @property
    def pulley_angles(self):
        """Pulley angles beta, rad, shape (n,)."""
        return self.data.qpos[self._qpos_pulley].copy()

    @property
    def pulley_rates(self):
        """Pulley rates beta_dot, rad/s, shape (n,)."""
        return self.data.qvel[self._pulley].copy()

    @property
    def applied_torques(self):
        """Motor torques applied in the last step, N m, shape (n,)."""
        return self.data.actuator_force.copy()

    def tensions(self):
        """
        Cable tensions T, N, shape (n,): the cable-limit constraint forces (0: slack).

        They belong to the data's last ``mj_forward`` (`step` returns those of its start).
        """
        d = self.data
        rows = d.tendon_efcadr       # each cable's limit row, -1 when it is not active
        return np.where(rows >= 0, d.efc_force[np.maximum(rows, 0)], 0.0)

    def slack(self, T=None):
        """Return, per cable, whether its tension is at most `SLACK_TENSION`, shape (n,)."""
        return (self.tensions() if T is None else np.asarray(T)) <= SLACK_TENSION

    def inverse_dynamics(self, X, X_dot, X_ddot, beta_ddot=None):
        """
        Motor torques and cable tensions that make the robot move as given (MuJoCo's model).

        The generalized force MuJoCo needs for the motion (``mj_inverse``: M qacc + bias -
        passive forces, constraints off) is split into motor torques tau on the hinges,
        cable tensions T along the tendons' Jacobians and the pulley-slide couplings'
        forces along the equality Jacobians; for n > 3 the least-norm tau (as eq. 27).

        Parameters
        ----------
        X, X_dot, X_ddot : array_like, shape (3,)
            End-effector position, velocity and acceleration.
        beta_ddot : array_like, shape (n,), optional
            Pulley accelerations (default: those of taut cables, from MuJoCo's tendon
            Jacobian and a finite difference of it along X_dot).

        Returns
        -------
        tau, T : ndarray, shape (n,)

        """
        m, d, n, r = self.model, self.data, self.n, self.robot.pulley_radius
        X, X_dot, X_ddot = (np.asarray(v, dtype=float) for v in (X, X_dot, X_ddot))
        saved = (d.qpos.copy(), d.qvel.copy(), d.time)
        beta, beta_dot = self._closure(X, X_dot)
        if beta_ddot is None:
            beta_ddot = self._closure_acceleration(X, X_dot, X_ddot)
        self._set_qpos(X, X_dot, beta, beta_dot)
        mujoco.mj_forward(m, d)  # constraint Jacobians at this state
        d.qacc[:] = 0.0
        d.qacc[self._ee], d.qacc[self._pulley] = X_ddot, beta_ddot
        d.qacc[self._slide] = -r * np.asarray(beta_ddot)
        rows = np.flatnonzero(d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        G = d.efc_J.reshape(d.nefc, m.nv)[rows]
        ten_J = tendon_jacobian(m, d)
        flags = m.opt.disableflags
        m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        try:
            mujoco.mj_inverse(m, d)
            f = d.qfrc_inverse.copy()
        finally:
            m.opt.disableflags = flags
            d.qpos[:], d.qvel[:], d.time = saved
            mujoco.mj_forward(m, d)
        S = np.zeros((m.nv, n))
        S[self._pulley, np.arange(n)] = 1.0
        # f = S tau - ten_J^T T + G^T lambda, unknowns z = [tau, T, lambda]
        A = np.hstack([S, -ten_J.T, G.T])
        z = np.linalg.lstsq(A, f, rcond=None)[0]
        N = scipy.linalg.null_space(A)
        if N.shape[1]:
            z = z + N @ np.linalg.lstsq(N[:n], -z[:n], rcond=None)[0]
        return z[:n], z[n:2 * n]

    def _closure_acceleration(self, X, X_dot, X_ddot):
        """beta_ddot of taut cables, -(J X_ddot + J_dot X_dot) / r (eqs. 5, 7)."""
        D = X - self.robot.P
        L = np.linalg.norm(D, axis=1)
        J = D / L[:, None]
        L_dot = J @ X_dot
        J_dot = X_dot[None, :] / L[:, None] - D * (L_dot / L ** 2)[:, None]
        return -(J @ X_ddot + J_dot @ X_dot) / self.robot.pulley_radius

    def holding_torques(self, X):
        """Motor torques that hold the robot at rest at X (MuJoCo's statics), shape (n,)."""
        zero = np.zeros(3)
        return self.inverse_dynamics(X, zero, zero, beta_ddot=np.zeros(self.n))[0]
