"""
Deadlines of the solvers: a time on time.perf_counter(), and a way to end them early.

Every solver stops at its deadline (`expired`, `left`). A process may also make every
deadline expire at once while a condition holds (`stop_when`): the worker process does
for a job of low priority (the second path of a slow balanced move) once another job is
waiting for it, so that job does not wait for that one's deadline.
"""

from contextlib import contextmanager
import time

_early = None       # a callable: every deadline has expired while it returns True


def left(deadline):
    """Return the seconds to `deadline` (time.perf_counter() seconds), 0 if stopped early."""
    if _early is not None and _early():
        return 0.0
    return deadline - time.perf_counter()


def expired(deadline):
    """Whether `deadline` (time.perf_counter() seconds) has passed, or the solves must end."""
    return time.perf_counter() >= deadline or (_early is not None and bool(_early()))


@contextmanager
def stop_when(condition):
    """Within the block, every deadline has also expired once ``condition()`` is true."""
    global _early
    previous, _early = _early, condition
    try:
        yield
    finally:
        _early = previous
