"""
Everything a robot's plans need built before the first one: no plan's wall time pays it.

`pipeline.plan` builds on first use what a request needs: the compiled C libraries of the
model and the limits (`problem.load_models`, 5-60 s per number of cables, cached on disk)
and the coarse direct method's NLPs (`direct.prepare`, 1-5 s each, per process). The time
budget excludes both, but the wall time of that first call does not. `prepare_solvers`
builds them ahead; `solver_kind` tells when a change of the robot needs new ones.
"""

from . import worker
from .problem import Heuristics, load_models
from ..direct.transcription import prepare
from ..indirect.limits import limit_kinds


def solver_kind(robot):
    """
    Return what the built libraries and NLPs of `robot` depend on.

    Two robots of the same kind plan with the same compiled code: the number of cables
    and which limits are finite (the masses, lengths and limit values are inputs).
    """
    return robot.n_cables, limit_kinds(robot)


def prepare_solvers(robot, coarse=True):
    """
    Build the compiled models of `robot` and, with `coarse`, every coarse NLP it may use.

    The NLPs: both interval counts (`Heuristics.coarse_intervals` and
    `Heuristics.slow_coarse_intervals`, the defaults), with the least-violation and
    minimum-time problems where the robot has limits. The worker process of the
    unbalanced solves (`worker.warm`) builds its own meanwhile.
    """
    load_models(robot)
    worker.warm(robot)
    if not coarse:
        return
    finite = limit_kinds(robot)
    heuristics = Heuristics()
    for intervals in sorted({heuristics.coarse_intervals, heuristics.slow_coarse_intervals}):
        prepare(robot.n_cables, intervals, least_violation=robot.has_limits,
                minimum_time=robot.has_limits, tension_rows=finite[0] or finite[1],
                speed_rows=finite[4])
