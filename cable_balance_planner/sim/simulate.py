"""
Execute a plan in the simulator: `simulate(result, robot, counterweights, ...)`.

The plan's pulley trajectory (angles beta, rates, accelerations and torques tau, sampled
as the node publishes ``~/pulley_trajectory``) goes to one `MotorDriver` per pulley, which
drives the MuJoCo robot of `CableRobotSim` from the plan's start. The result holds the
executed motion, the measured tensions, the tracking errors against the plan and the
slack events.
"""

from dataclasses import dataclass, field

import numpy as np

from .driver import DEFAULT_KD, DEFAULT_KP, MotorDriver, PulleyTrajectory
from .mjcf import TIMESTEP
from .robot_sim import CableRobotSim, SLACK_TENSION

# Sampling of the plan handed to the drivers, Hz (the node's default sample_rate).
DEFAULT_SAMPLE_RATE = 100.0
# A measured tension agrees with the planned one within this fraction or `TENSION_FLOOR`.
TENSION_TOLERANCE = 0.01
TENSION_FLOOR = 0.1
# A planned tension within this of zero is a cable slack by plan (its limit T >= 0
# active), N: measured slack there is no slack event.
PLANNED_SLACK = 1e-3


@dataclass
class SimulationResult:
    """
    An executed plan: the simulated motion, measured tensions, errors and slack events.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Times, s, from the plan's start (one per physics step).
    X, X_dot : ndarray, shape (3, m)
        Executed end-effector position and velocity.
    beta, beta_dot : ndarray, shape (n, m)
        Executed pulley angles and rates.
    tau : ndarray, shape (n, m)
        Applied motor torques, N m (after saturation).
    T : ndarray, shape (n, m)
        Measured cable tensions, N (0: slack).
    X_plan, T_plan, beta_plan, tau_plan : ndarray
        The plan at the same times (held at its goal after tf).
    position_error : ndarray, shape (m,)
        ||X - X_plan||, m.
    tension_error : ndarray, shape (n, m)
        T - T_plan, N.
    slack_events : list of dict
        Runs of steps with a cable slack that the plan has taut or pushing
        (`slack_events`).
    saturated : ndarray of bool, shape (n, m)
        Steps where a driver hit max_torque.
    final_time : float
        The plan's tf, s.

    """

    t: np.ndarray
    X: np.ndarray
    X_dot: np.ndarray
    beta: np.ndarray
    beta_dot: np.ndarray
    tau: np.ndarray
    T: np.ndarray
    X_plan: np.ndarray
    T_plan: np.ndarray
    beta_plan: np.ndarray
    tau_plan: np.ndarray
    final_time: float
    slack_events: list = field(default_factory=list)
    saturated: np.ndarray = None

    @property
    def position_error(self):
        """||X - X_plan|| at every step, m, shape (m,)."""
        return np.linalg.norm(self.X - self.X_plan, axis=0)

    @property
    def tension_error(self):
        """Measured minus planned tension, N, shape (n, m)."""
        return self.T - self.T_plan

    def _motion(self):
        return self.t <= self.final_time + 1e-12

    @property
    def max_position_error(self):
        """Largest tracking error over the motion [0, tf], m."""
        return float(np.max(self.position_error[self._motion()]))

    @property
    def end_position_error(self):
        """||X(tf) - goal||, m."""
        k = int(np.argmin(np.abs(self.t - self.final_time)))
        return float(self.position_error[k])

    @property
    def max_tension_error(self):
        """Largest |T - T_plan| over the motion, N."""
        return float(np.max(np.abs(self.tension_error[:, self._motion()])))

    @property
    def max_relative_tension_error(self):
        """Largest |T - T_plan| / max(|T_plan|, TENSION_FLOOR / TENSION_TOLERANCE)."""
        motion = self._motion()
        scale = np.maximum(np.abs(self.T_plan[:, motion]), TENSION_FLOOR / TENSION_TOLERANCE)
        return float(np.max(np.abs(self.tension_error[:, motion]) / scale))

    @property
    def tensions_agree(self):
        """Every measured tension within 1 % (or 0.1 N) of the planned one over the motion."""
        return self.max_relative_tension_error <= TENSION_TOLERANCE


def slack_events(t, T, T_plan=None, threshold=SLACK_TENSION):
    """
    Return the runs of samples where a cable is slack and the plan did not say so.

    A sample is slack when the measured tension is at most `threshold`; with a plan it
    counts only where the planned tension is not zero too (|T_plan| > `PLANNED_SLACK`: a
    cable planned at T = 0, its min_tension limit active, is slack by plan).

    Parameters
    ----------
    t : ndarray, shape (m,)
        Sample times, s.
    T : ndarray, shape (n, m)
        Measured tensions, N.
    T_plan : ndarray, shape (n, m), optional
        Planned tensions, N.
    threshold : float
        Largest tension of a slack cable, N.

    Returns
    -------
    list of dict
        {cable (1-based), t_start, t_end, samples, planned_min, planned_max} (the planned
        tension's range over the run, N; None without a plan), by cable then time.

    """
    slack = np.asarray(T) <= threshold
    if T_plan is not None:
        slack &= np.abs(T_plan) > PLANNED_SLACK
    events = []
    for i, row in enumerate(slack):
        edges = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            planned = (None, None) if T_plan is None else (float(np.min(T_plan[i, a:b])),
                                                           float(np.max(T_plan[i, a:b])))
            events.append({'cable': i + 1, 't_start': float(t[a]), 't_end': float(t[b - 1]),
                           'samples': int(b - a), 'planned_min': planned[0],
                           'planned_max': planned[1]})
    return events


def plan_trajectory(result, sample_rate=DEFAULT_SAMPLE_RATE):
    """
    Return the plan's pulley trajectory as the node publishes it (stamp 0: start now).

    Parameters
    ----------
    result : PlanResult
        A successful plan.
    sample_rate : float
        Points per second, Hz.

    Returns
    -------
    PulleyTrajectory

    """
    samples = result.sample_rate(sample_rate)
    return PulleyTrajectory(stamp=0.0, t=samples.t, positions=samples.beta.T,
                            velocities=samples.beta_dot.T,
                            accelerations=samples.beta_ddot.T, effort=samples.tau.T)


def simulate(result, robot=None, counterweights=None, *, kp=DEFAULT_KP, kd=DEFAULT_KD,
             feedforward=True, feedback=True, hold_time=0.0,
             sample_rate=DEFAULT_SAMPLE_RATE, timestep=TIMESTEP):
    """
    Execute the plan `result` on the simulated robot.

    Parameters
    ----------
    result : PlanResult
        A plan of `cable_balance_planner.plan` with a trajectory.
    robot : RobotParameters, optional
        The simulated robot (default the plan's); its ``max_torque`` saturates the drivers.
    counterweights : array_like, shape (n,), optional
        Mounted masses, kg (default the plan's counterweights).
    kp, kd : float or array_like, shape (n,)
        Driver PD gains, N m/rad and N m s/rad.
    feedforward, feedback : bool
        Drive with the planned torques; with the PD terms (feedback=False: open loop).
    hold_time : float
        Simulated time after tf, s (the drivers hold the goal).
    sample_rate : float
        Points per second of the trajectory handed to the drivers, Hz.
    timestep : float
        Physics time step, s.

    Returns
    -------
    SimulationResult

    """
    if getattr(result, 'sol', None) is None:
        raise ValueError(f'the plan has no trajectory ({result.status}: {result.message})')
    if not np.isfinite(hold_time) or hold_time < 0.0:
        raise ValueError(f'hold_time must be >= 0 s, got {hold_time}')
    robot = result.robot if robot is None else robot
    mc = result.counterweights if counterweights is None else counterweights
    sim = CableRobotSim(robot, mc, timestep=timestep)
    trajectory = plan_trajectory(result, sample_rate)
    start_velocity = getattr(result, 'start_velocity', None)
    sim.set_state(result.start, start_velocity, time=0.0)
    driver = MotorDriver(robot.n_cables, trajectory.positions[0], trajectory.effort[0],
                         kp=kp, kd=kd, max_torque=robot.tau_max, feedforward=feedforward,
                         feedback=feedback)
    driver.submit(trajectory, now=0.0)
    steps = int(round((result.final_time + hold_time) / sim.timestep)) + 1
    n = robot.n_cables
    rec = {name: np.empty((size, steps)) for name, size in
           (('X', 3), ('X_dot', 3), ('beta', n), ('beta_dot', n), ('tau', n), ('T', n))}
    saturated = np.zeros((n, steps), dtype=bool)
    t = np.empty(steps)
    for k in range(steps):
        t[k] = sim.time
        beta, beta_dot = sim.pulley_angles, sim.pulley_rates
        rec['X'][:, k], rec['X_dot'][:, k] = sim.position, sim.velocity
        rec['beta'][:, k], rec['beta_dot'][:, k] = beta, beta_dot
        tau = driver.torque(t[k], beta, beta_dot)
        rec['T'][:, k] = sim.step(tau)
        rec['tau'][:, k], saturated[:, k] = tau, driver.saturated
    planned = result.evaluate(np.minimum(t, result.final_time))
    return SimulationResult(t=t, X_plan=planned.X, T_plan=planned.T, beta_plan=planned.beta,
                            tau_plan=planned.tau, final_time=float(result.final_time),
                            slack_events=slack_events(t, rec['T'], planned.T),
                            saturated=saturated,
                            **rec)
