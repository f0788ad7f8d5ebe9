"""
The planning problem, its time budget and the heuristics of the pipeline.

A request is checked once (`check_request`) and becomes a `Problem`: the robot and its
compiled models, the boundary conditions (`Ends`), tf, the mode, the masses, the solver
options and the pipeline's `Heuristics`. Every stage of the pipeline (`stages`) takes a
Problem and a `Budget` and returns an `Attempt`, so a new boundary condition or limit is a
field here, not an argument of every function.
"""

from dataclasses import dataclass, field, replace
import math
import threading
import time

import numpy as np

from .ranges import MAX_COUNTERWEIGHT, MAX_MOTION_TIME
from ..deadline import expired, left as time_left
from ..indirect.bvp import SolverOptions
from ..indirect.limit_library import load_law
from ..indirect.limits import ConstrainedSystem
from ..indirect.margins import limit_kinds
from ..indirect.pmp import CanonicalSystem
from ..model.ends import Ends
from ..model.robot_model import RobotModel
from ..result import MODES


@dataclass(frozen=True)
class Heuristics:
    """
    The pipeline's thresholds and budget shares, each with the reason for its value.

    Attributes
    ----------
    fast_path_share : float
        Share of the time budget the fast path (the unconstrained indirect solve from the
        minimum-jerk guess) may use before the globalisation takes over.
    hard_fast_path_share : float
        The same for tasks where the minimum-jerk guess is known to be poor: slow motions
        (tf > `slow_motion_time`) and ends within `near_anchor_plane` of the anchor plane,
        whose optima dive far from it. Where it answers a slow balanced move it does so
        within 0.25 s (4 of the 22 slow ones of the robustness benchmark's first 60 paper
        tasks); the others spend all of it, which the minimality checks need more.
    slow_motion_time : float
        s; see `hard_fast_path_share` and `slow_coarse_intervals`.
    near_anchor_plane : float
        m; see `hard_fast_path_share`.
    coarse_intervals : int
        Intervals of the coarse direct solve.
    slow_coarse_intervals : int
        The same for slow balanced motions (tf > `slow_motion_time`), whose optima with
        heavy counterweights swing several times (on slow paper-robot tasks 21 of 23
        balanced plans instead of 19; in fixed mode 60 intervals cost more than they help:
        13 of 15 slow four- and six-cable plans instead of 15).
    alternative_coarse_intervals : int
        Intervals of the coarse direct solve of the second path that slow balanced moves
        get on the second core (`pipeline.start_alternative`). Which slow tasks the
        fixed-mode solve at the coarse masses fails on depends on the resolution: of the
        40 tasks of the slow-move benchmark, 2 get no balanced plan in 2 s at 60 intervals,
        2 others at 90.
    alternative_margin : float
        Share of the time budget by which that second path ends before the end of the
        window a request without a plan waits for the worker (`gap_share` past the
        deadline): its answer must be back (unpickled) by then.
    small_violation : float
        The barrier continuation starts from the unconstrained optimum when its worst
        violation is at most this fraction of the limit's scale (m g for tensions, the
        limit for torques, 1 m for the floor); beyond, the coarse direct solve gives the
        guess.
    barrier_share : float
        Share of the time left that barrier continuation may use, so that the
        globalisation keeps its time.
    rebalance_share : float
        Share of the time left that the balanced solve from the fixed-mode solution at the
        coarse masses may use before the balanced solve from the coarse solution itself
        gets the rest.
    block_size : int
        With more than three cables, the masses freed from that fixed-mode solution: as
        many as the end effector has degrees of freedom.
    hard_motion_time : float
        s. Minimality checks run for more than three cables or motions slower than this,
        where the extremals found from the minimum-jerk guess are known not to be minima
        (and in balanced mode for ends near the anchor plane, or plans found from the
        coarse direct solve: `pipeline.needs_check`).
    minimality_tol : float
        Relative margin of the checks: a fixed-mode J lower than the balanced one by more
        than this shows a better minimum (two solves of one extremal at the default tol
        agree in J to ~2e-6: a tighter margin restarts the balanced solve for nothing).
    coarse_margin : float
        A coarse J lower by more than this (relative) than the coarse J of the plan's own
        basin shows a better basin. Basins are ranked at one resolution: the coarse
        solution's discretisation error in J is ~0.2 % on fast moves but 5-30 % on slow
        balanced ones (J 1e-5-1e-2), more than the gaps between basins.
    basin_radius : float
        kg; a coarse solution whose masses are all within this of the plan's lies in the
        plan's basin (coarse and fine optima of one basin differ by up to 0.03 kg on the
        paper tasks the direct method confirmed; one 0.1 kg apart was a plan 5 % above the
        direct method's best; the audit's distinct basins differ by 0.6-1.7 kg).
    fixed_check_share : float
        Share of the budget left at the minimality checks of a balanced plan kept for the
        fixed-mode check after the coarse multi-start (one indirect solve from a coarse
        solution, 0.1-0.3 s).
    objective_floor : float
        The objective floor of balanced mode, relative to the effort of the unbalanced
        minimum-jerk motion (`guess.unbalanced_effort`): a plan whose J is at most this far
        above the lower bound J >= 0 cannot be improved by more, whatever the masses. Slow
        moves of four- and six-cable robots reach it (counterweights that balance the
        motion: J ~ 1e-9 of that effort at the coarse masses), where the balancing masses
        form a family along which J is flat, the balanced BVP is singular in them and its
        final solve diverges; the fixed-mode optimum at the coarse masses is the answer.
    fastest_step : float
        s; the first step of the search for the fastest feasible time around the coarse
        estimate (then doubled until the bracket holds the answer).
    fastest_tol : float
        s; the width of that search's final bracket.
    min_bracket : float
        s; the shortest tf it tries.
    trial_share : float
        Share of the remaining budget each trial of an infeasible request's search may use.
    gap_share : float
        Share of the time budget that the unbalanced solve behind the certified gap of an
        approximate balanced plan may take past the deadline (the gap needs J_unb).

    """

    fast_path_share: float = 0.5
    hard_fast_path_share: float = 0.1
    slow_motion_time: float = 5.0
    near_anchor_plane: float = 0.2
    coarse_intervals: int = 30
    slow_coarse_intervals: int = 60
    alternative_coarse_intervals: int = 90
    alternative_margin: float = 0.05
    small_violation: float = 0.2
    barrier_share: float = 0.5
    rebalance_share: float = 0.8
    block_size: int = 3
    hard_motion_time: float = 2.0
    minimality_tol: float = 1e-5
    coarse_margin: float = 0.01
    basin_radius: float = 0.05
    fixed_check_share: float = 0.3
    objective_floor: float = 1e-6
    fastest_step: float = 2e-3
    fastest_tol: float = 1e-3
    min_bracket: float = 1e-3
    trial_share: float = 0.5
    gap_share: float = 0.15


HEURISTICS = Heuristics()


@dataclass(frozen=True)
class Problem:
    """
    One checked request: everything the stages of the pipeline need to know about it.

    Attributes
    ----------
    robot : RobotParameters
        The robot with its limits.
    system : CanonicalSystem
        The canonical equations (eqs. 23-30) of the robot, compiled.
    model : RobotModel
        The robot's dynamics (eqs. 2-18), compiled.
    ends : Ends
        Boundary conditions: start, start velocity, goal (at rest).
    final_time : float
        tf, s.
    mode : {'balanced', 'fixed'}
        As requested (the result's mode).
    mc : ndarray, shape (n,) or None
        The masses held fixed; None: optimised (balanced mode).
    options : SolverOptions
        Tolerances, mesh limits and the time budget.
    heuristics : Heuristics
        The pipeline's thresholds and budget shares.

    """

    robot: object
    system: object
    model: object
    ends: Ends
    final_time: float
    mode: str
    mc: object
    options: SolverOptions
    heuristics: Heuristics = field(default=HEURISTICS)

    @property
    def start(self):
        """X(0), shape (3,)."""
        return self.ends.start

    @property
    def goal(self):
        """X(tf), shape (3,)."""
        return self.ends.goal

    @property
    def balanced(self):
        """Return whether the masses are unknowns of the problem (balanced mode)."""
        return self.mc is None

    @property
    def slow(self):
        """Return whether the motion is slower than ``heuristics.slow_motion_time``."""
        return self.final_time > self.heuristics.slow_motion_time

    @property
    def near_anchor_plane(self):
        """Whether an end is within ``heuristics.near_anchor_plane`` of the lowest anchor."""
        z_top = float(np.min(self.robot.P[:, 2]))
        return max(self.start[2], self.goal[2]) > z_top - self.heuristics.near_anchor_plane

    @property
    def poor_guess(self):
        """Whether the minimum-jerk guess is known to be poor: slow, or near the anchors."""
        return self.slow or self.near_anchor_plane

    def fixed(self, mc):
        """Return the same problem with the masses held at `mc` (mode 'fixed')."""
        return replace(self, mode='fixed', mc=np.asarray(mc, dtype=float))

    def at_time(self, final_time):
        """Return the same problem with another motion time."""
        return replace(self, final_time=float(final_time))

    def coarse_intervals(self):
        """Return the intervals of the coarse direct solve of this problem."""
        h = self.heuristics
        return h.slow_coarse_intervals if self.balanced and self.slow else h.coarse_intervals


class Budget:
    """
    The time budget of one plan: a deadline on time.perf_counter(), and shares of it.

    Parameters
    ----------
    deadline : float
        time.perf_counter() value at which the plan gives up.

    """

    def __init__(self, deadline):
        self.deadline = float(deadline)

    @classmethod
    def of(cls, seconds):
        """Return a budget of `seconds` from now."""
        return cls(time.perf_counter() + seconds)

    def left(self):
        """Return the seconds remaining, negative once spent (0 if stopped early)."""
        return time_left(self.deadline)

    def spent(self):
        """Return True once the deadline has passed (or the solves were stopped early)."""
        return expired(self.deadline)

    def share(self, fraction):
        """Return a sub-budget: that `fraction` of the time left (extending it stays local)."""
        return Budget(time.perf_counter() + fraction * self.left())

    def until(self, deadline):
        """Return a budget ending at the earlier of this deadline and `deadline`."""
        return Budget(min(self.deadline, deadline))

    def extend(self, seconds):
        """Give `seconds` more, not charged to the plan (the one-time build of a coarse NLP)."""
        self.deadline += seconds

    def outcome(self):
        """Return how a stage that gave nothing ended: 'time_budget' once spent, else 'failed'."""
        return 'time_budget' if self.spent() else 'failed'


def check_request(robot, start, goal, final_time, mode, counterweights, start_velocity=None):
    """
    Validate a plan request; return (Ends, final_time, counterweights or None).

    Raises
    ------
    ValueError
        Naming the argument and what is wrong with it.

    """
    if mode not in MODES:
        raise ValueError(f"mode must be 'balanced' or 'fixed', got {mode!r}")
    start = robot.check_position(start, 'start')
    goal = robot.check_position(goal, 'goal')
    ends = Ends(start, goal, _check_velocity(start_velocity))
    try:
        final_time = float(final_time)
    except (TypeError, ValueError):
        raise ValueError(f'final_time must be a number of seconds, got {final_time!r}') from None
    if not math.isfinite(final_time) or final_time <= 0.0:
        raise ValueError(f'final_time must be finite and > 0 s, got {final_time:g}')
    if final_time > MAX_MOTION_TIME:
        raise ValueError(f'final_time must be at most {MAX_MOTION_TIME:g} s, got '
                         f'{final_time:g}')
    n = robot.n_cables
    if mode == 'balanced':
        if counterweights is not None:
            raise ValueError("counterweights are given only in mode 'fixed'; mode 'balanced' "
                             'finds them')
        return ends, final_time, None
    if counterweights is None:
        return ends, final_time, np.zeros(n)
    try:
        mc = np.array(counterweights, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'counterweights must be {n} numbers (kg)') from None
    if mc.shape != (n,):
        raise ValueError(f'counterweights must be {n} numbers (kg), one per cable, '
                         f'got shape {mc.shape}')
    if not np.all(np.isfinite(mc)) or np.any(mc < 0.0):
        raise ValueError(f'counterweights must be finite and >= 0 kg, got {mc.tolist()}')
    if np.any(mc > MAX_COUNTERWEIGHT):
        raise ValueError(f'counterweights must be at most {MAX_COUNTERWEIGHT:g} kg, got '
                         f'{mc.tolist()}')
    return ends, final_time, mc


def _check_velocity(start_velocity):
    """Return the start velocity as shape (3,) (zeros for None); ValueError if malformed."""
    if start_velocity is None:
        return np.zeros(3)
    try:
        v0 = np.array(start_velocity, dtype=float)
    except (TypeError, ValueError):
        raise ValueError('start_velocity must be three numbers [vx, vy, vz] (m/s)') from None
    if v0.shape != (3,):
        raise ValueError(f'start_velocity must be three numbers [vx, vy, vz] (m/s), got '
                         f'shape {v0.shape}')
    if not np.all(np.isfinite(v0)):
        raise ValueError(f'start_velocity must be finite, got {v0.tolist()}')
    return v0 + 0.0     # no -0.0 components


def make_options(solver_options):
    """Return SolverOptions from keyword options; unknown names are a ValueError."""
    unknown = set(solver_options) - set(SolverOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f'unknown solver option(s): {", ".join(sorted(unknown))}')
    return SolverOptions(**solver_options)


def load_models(robot):
    """
    Return the CanonicalSystem and RobotModel of `robot`, the limits' functions loaded too.

    The first call for a number of cables compiles the model once (cached on disk):
    `codegen` logs it. With limits, the exact law's and the limits' libraries are built
    here too, so that no plan's time budget pays for them. Each library is built in a
    thread of its own, all at once (each build runs its compilers in parallel, largest
    function first; benchmarks/bench_compile.py); the constructors are then called again,
    which load the built functions from their cache or raise what went wrong.
    """
    builds = [lambda: CanonicalSystem(robot), lambda: RobotModel(robot)]
    if robot.has_limits:
        builds += [lambda: ConstrainedSystem(robot, 1.0, 1.0),
                   lambda: load_law(robot.n_cables, limit_kinds(robot)[4])]
    builders = [threading.Thread(target=_build_quietly, args=(build,),
                                 name='cbp-library-build', daemon=True) for build in builds]
    for builder in builders:
        builder.start()
    for builder in builders:
        builder.join()
    system, model = CanonicalSystem(robot), RobotModel(robot)
    if robot.has_limits:
        ConstrainedSystem(robot, 1.0, 1.0)
    return system, model


def _build_quietly(build):
    """Call `build` (a library's loader); an error is raised again by the caller."""
    try:
        build()
    except Exception:   # noqa: B902 (load_models calls the constructor again and raises it)
        pass


def build_problem(robot, ends, final_time, mode, mc, options):
    """Return the Problem of a checked request (the robot's models loaded or compiled)."""
    system, model = load_models(robot)
    return Problem(robot, system, model, ends, final_time, mode, mc, options)
