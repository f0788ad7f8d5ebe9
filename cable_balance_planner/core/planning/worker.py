"""
The unbalanced solve on the second core: J_unb while the balanced solve runs.

Every balanced plan reports J_unb, the optimum of the same task with all counterweights
zero (`objective_unbalanced`, and the certified gap ``balance_gap`` = J / J_unb of an
`approximate` plan). On a slow move that solve takes 0.5-2.5 s, as long as the balanced
solve itself, so done after it, it does not fit in the time budget. `submit_unbalanced`
starts it at once in a worker process, one per planning process and started on first use
(a plain subprocess of the same Python running `main`, with the same copy of the package:
not multiprocessing, whose spawned processes run the user's ``__main__`` again), so the
two cores of a
machine share the work. The worker serves one job after another; its answers come back
as `concurrent.futures.Future` objects. Where the worker cannot run (one core, no
subprocess, a crash) `submit_unbalanced` returns None and the pipeline solves J_unb
after the balanced plan, as before.

The protocol: pickled ``(job id, arguments)`` on the worker's stdin, pickled
``(job id, ('ok', value) or ('error', text))`` on a pipe of its own (the native solvers'
prints go to its stderr).
"""

import atexit
from concurrent.futures import Future
import itertools
import os
import pickle
import subprocess
import sys
import threading

# Set CBP_NO_WORKER=1 to keep every solve in the planning process (e.g. to profile it).
DISABLE_ENV = 'CBP_NO_WORKER'


class Worker:
    """One worker process and the futures of its jobs."""

    def __init__(self):
        self._lock = threading.Lock()
        self._jobs = {}
        self._ids = itertools.count()
        read_fd, write_fd = os.pipe()
        # the package this process imported, first on the worker's path
        root = os.path.dirname(os.path.dirname(os.path.abspath(
            sys.modules['cable_balance_planner'].__file__)))
        code = (f'import sys; sys.path.insert(0, {root!r}); '
                f'from {__name__} import main; main({write_fd})')
        self.process = subprocess.Popen(
            [sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
            pass_fds=(write_fd,), close_fds=True)
        os.close(write_fd)
        self._answers = os.fdopen(read_fd, 'rb')
        self.alive = True
        threading.Thread(target=self._read, name='cbp-worker-reader', daemon=True).start()

    def submit(self, function, *args):
        """Run ``function(*args)`` in the worker (a module-level function); return a Future."""
        future = Future()
        with self._lock:
            if not self.alive:
                raise RuntimeError('the worker process has ended')
            job = next(self._ids)
            self._jobs[job] = future
            try:
                pickle.dump((job, (function.__module__, function.__name__, args)),
                            self.process.stdin)
                self.process.stdin.flush()
            except (OSError, ValueError, pickle.PicklingError) as error:
                self._jobs.pop(job, None)
                self.alive = False
                raise RuntimeError(f'the worker process does not take jobs: {error}')
        return future

    def _read(self):
        """Complete the futures as the answers come back; fail the rest when it ends."""
        while True:
            try:
                job, (kind, value) = pickle.load(self._answers)
            except (EOFError, OSError, pickle.UnpicklingError, ValueError, TypeError):
                break
            with self._lock:
                future = self._jobs.pop(job, None)
            if future is None:
                continue
            if kind == 'ok':
                future.set_result(value)
            else:
                future.set_exception(RuntimeError(f'in the worker process: {value}'))
        with self._lock:
            self.alive = False
            jobs, self._jobs = self._jobs, {}
        for future in jobs.values():
            future.set_exception(RuntimeError('the worker process ended'))

    def close(self):
        """End the worker: its stdin closes; one still busy after 0.5 s is killed."""
        with self._lock:
            self.alive = False
        try:
            self.process.stdin.close()
        except OSError:
            pass
        try:
            self.process.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


_WORKER = None
_WORKER_LOCK = threading.Lock()


def worker():
    """Return the process's worker, started on first use (None where none can run)."""
    global _WORKER
    if os.environ.get(DISABLE_ENV) or (os.cpu_count() or 1) < 2:
        return None
    with _WORKER_LOCK:
        if _WORKER is None or not _WORKER.alive:
            try:
                _WORKER = Worker()
            except OSError:
                _WORKER = None
        return _WORKER


def shutdown():
    """End the worker process, if one runs (at exit, and for tests)."""
    global _WORKER
    with _WORKER_LOCK:
        current, _WORKER = _WORKER, None
    if current is not None:
        current.close()


atexit.register(shutdown)


def submit(function, *args):
    """Run ``function(*args)`` in the worker; return a Future, or None without a worker."""
    current = worker()
    if current is None:
        return None
    try:
        return current.submit(function, *args)
    except RuntimeError:
        return None


def submit_unbalanced(problem, deadline):
    """
    Start the unbalanced solve of `problem`'s task (all masses zero) in the worker.

    Parameters
    ----------
    problem : Problem
        The balanced problem (its robot, ends, tf and options are sent).
    deadline : float
        time.perf_counter() value at which the solve gives up (the clock is system-wide).

    Returns
    -------
    Future or None
        Its result is ``(status, objective)`` of the unbalanced plan.

    """
    return submit(solve_unbalanced, problem.robot, problem.ends, problem.final_time,
                  problem.options, float(deadline))


def warm(robot):
    """Load `robot`'s models and build its fixed-mode coarse NLPs in the worker (async)."""
    return submit(prepare_unbalanced, robot)


# --- run in the worker -----------------------------------------------------------------

def solve_unbalanced(robot, ends, final_time, options, deadline):
    """Return (status, objective) of the task with every counterweight zero."""
    import numpy as np
    from .pipeline import solve_plan
    from .problem import Budget, build_problem
    problem = build_problem(robot, ends, final_time, 'fixed', np.zeros(robot.n_cables),
                            options)
    result = solve_plan(problem, Budget(deadline), fastest=False)
    objective = float(result.objective) if result.success else None
    return result.status, objective


def prepare_unbalanced(robot):
    """Build what the unbalanced solves of `robot` need; return True."""
    from .problem import Heuristics, load_models
    from .stages import prepare_coarse
    load_models(robot)
    prepare_coarse(robot, Heuristics().coarse_intervals)
    return True


def main(answer_fd):
    """Serve jobs from stdin until it closes; answers on the file descriptor `answer_fd`."""
    import importlib
    import signal
    # Ctrl-C reaches the whole process group: the planning process decides, the worker
    # ends when its stdin closes
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = os.fdopen(answer_fd, 'wb')
    jobs = sys.stdin.buffer
    os.dup2(2, 1)       # the native solvers' prints must not reach the protocol
    while True:
        try:
            job, (module, name, args) = pickle.load(jobs)
        except (EOFError, OSError, pickle.UnpicklingError):
            return
        try:
            value = ('ok', getattr(importlib.import_module(module), name)(*args))
        except Exception as error:      # noqa: B902 - every failure goes back as an answer
            value = ('error', f'{type(error).__name__}: {error}')
        try:
            pickle.dump((job, value), answers)
            answers.flush()
        except (OSError, pickle.PicklingError):
            return
