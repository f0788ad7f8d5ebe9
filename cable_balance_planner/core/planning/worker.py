"""
The second core's jobs: J_unb, and a second path for slow balanced moves.

Every balanced plan reports J_unb, the optimum of the same task with all counterweights
zero (`objective_unbalanced`, and the certified gap ``balance_gap`` = J / J_unb of an
`approximate` plan). On a slow move that solve takes 0.5-2.5 s, as long as the balanced
solve itself, so done after it, it does not fit in the time budget. `submit_unbalanced`
starts it at once in a worker process, one per planning process, started by `warm` (which
`warmup.prepare_solvers` calls: the node's warm-up, the benchmarks; a plan never starts it,
so a one-shot call pays nothing) and used for a robot once it has built that robot's
models (a plain subprocess of the same Python running `main`, with the same copy of the package:
not multiprocessing, whose spawned processes run the user's ``__main__`` again), so the
two cores of a
machine share the work. The worker serves one job after another; its answers come back
as `concurrent.futures.Future` objects. Where the worker is not ready for the robot (not
warmed, one core, a crash) `submit_unbalanced` returns None and the pipeline solves J_unb
after the balanced plan, as before.

A slow balanced move also gets a second path after its J_unb (`submit_alternative`: the
globalisation at another coarse resolution, `pipeline.start_alternative`). It is of low
priority: a job that comes while it runs ends it at once (`deadline.stop_when`).

The protocol: pickled ``(job id, arguments)`` on the worker's stdin, pickled
``(job id, ('ok', value) or ('error', text))`` on a pipe of its own (the native solvers'
prints go to its stderr).
"""

import atexit
from concurrent.futures import Future
from contextlib import nullcontext
import itertools
import os
import pickle
import queue
import subprocess
import sys
import threading
import time

from ..deadline import stop_when

# Set CBP_NO_WORKER=1 to keep every solve in the planning process (e.g. to profile it).
DISABLE_ENV = 'CBP_NO_WORKER'
_SERIALS = itertools.count()
# The worker runs at this niceness (it takes idle CPU only: a planning process that
# serves goals comes first) ...
WORKER_NICENESS = 10
# ... and single-threaded unless these are set.
THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


class Worker:
    """One worker process and the futures of its jobs."""

    def __init__(self):
        self.serial = next(_SERIALS)
        self._lock = threading.Lock()
        self._jobs = {}
        self._ids = itertools.count()
        read_fd, write_fd = os.pipe()
        # the package this process imported, first on the worker's path
        root = os.path.dirname(os.path.dirname(os.path.abspath(
            sys.modules['cable_balance_planner'].__file__)))
        code = (f'import sys; sys.path.insert(0, {root!r}); '
                f'from {__name__} import main; main({write_fd})')
        # one core's worth: BLAS threads of its own would compete with the planning process
        env = {**dict.fromkeys(THREAD_VARIABLES, '1'), **os.environ}
        self.process = subprocess.Popen(
            [sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
            pass_fds=(write_fd,), close_fds=True, env=env)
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
# (worker serial, robot kind) pairs whose models and NLPs that worker has built (and with
# 'alternative' added: the second path's NLP too)
_READY = set()
# the same keys with 'alternative': the Future of that build, once asked for
_BUILDING = {}


def worker(start=True):
    """Return the process's worker, started if `start` (None where none runs or can)."""
    global _WORKER
    if os.environ.get(DISABLE_ENV) or (os.cpu_count() or 1) < 2:
        return None
    with _WORKER_LOCK:
        if not start:
            return _WORKER if _WORKER is not None and _WORKER.alive else None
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


def submit(function, *args, start=True):
    """Run ``function(*args)`` in the worker; return a Future, or None without a worker."""
    current = worker(start)
    if current is None:
        return None
    try:
        return current.submit(function, *args)
    except RuntimeError:
        return None


def _kind(robot):
    """Return what the worker's compiled code for `robot` depends on (`solver_kind`)."""
    from ..indirect.margins import limit_kinds
    return robot.n_cables, limit_kinds(robot)


def ready(robot, alternative=False):
    """
    Whether a running worker has built what the unbalanced solves of `robot` need.

    `alternative`: and what its second path needs (`submit_alternative`).
    """
    current = worker(start=False)
    key = (current.serial, _kind(robot)) if current is not None else None
    return key is not None and (key + ('alternative',) if alternative else key) in _READY


def wait_ready(robot, seconds=300.0):
    """
    Warm the worker for `robot` (`warm`), build its second path (`build_alternative`), wait.

    For benchmarks and tests that must not time the first plans without it. Returns
    whether it is `ready` (False: no worker, or not within `seconds`).
    """
    future = warm(robot)
    try:
        if future is None or future.result(timeout=seconds) is not True:
            return False
        built = build_alternative(robot)
        if built is None or built.result(timeout=seconds) is not True:
            return False
    except (TimeoutError, RuntimeError):
        return False
    end = time.monotonic() + 1.0        # its done-callback marks it ready
    while not ready(robot, alternative=True) and time.monotonic() < end:
        time.sleep(0.01)
    return ready(robot, alternative=True)


def submit_unbalanced(problem, deadline):
    """
    Start the unbalanced solve of `problem`'s task (all masses zero) in the worker.

    Only in a worker that is `ready` for the robot: one still starting would answer too
    late to help.

    Parameters
    ----------
    problem : Problem
        The balanced problem (its robot, ends, tf and options are sent).
    deadline : float
        time.perf_counter() value at which the solve gives up (the clock is system-wide).

    Returns
    -------
    Future or None
        Its result is ``(status, objective, plan)`` of the unbalanced solve: `plan` the
        PlanResult when it succeeded (its system, with the control law of the limits it
        was solved with, is rebuilt in the planning process), else None.

    """
    if not ready(problem.robot):
        return None
    return submit(solve_unbalanced, problem.robot, problem.ends, problem.final_time,
                  problem.options, float(deadline), start=False)


def submit_alternative(problem, deadline):
    """
    Start the second path of a slow balanced move in the worker (`solve_alternative`).

    Only in a worker that is `ready` for it: its coarse NLP is built on the first request
    that would use it (`build_alternative`), which then goes without.

    Returns
    -------
    Future or None
        Its result is None or ``(kind, plan)``: 'success' for a balanced plan of the
        globalisation, 'verified' for its best plan within the limits and optimal for its
        masses (the anytime answer).

    """
    if not ready(problem.robot, alternative=True):
        build_alternative(problem.robot)        # for the next slow move
        return None
    return submit(solve_alternative, problem.robot, problem.ends, problem.final_time,
                  problem.options, float(deadline), start=False)


def end_second_path(future):
    """
    End the second path of `future` if it still runs: its plan has been answered.

    A job waiting behind it ends it at once (`YIELDING`): this sends one that does
    nothing. Without it the second path of a plan with a large budget would hold the
    second core until its deadline, after the answer.
    """
    if future is not None and not future.done():
        submit(_nothing, start=False)


def _nothing():
    """Do nothing (the job that ends a second path)."""


def warm(robot):
    """
    Start the worker if needed and build `robot`'s models and NLPs in it (asynchronously).

    Returns
    -------
    Future or None
        Done when the worker is `ready` for `robot` (None: no worker can run).

    """
    current = worker()
    if current is None:
        return None
    key = (current.serial, _kind(robot))
    if key in _READY:
        done = Future()
        done.set_result(True)
        return done
    try:
        future = current.submit(prepare_unbalanced, robot)
    except RuntimeError:
        return None

    future.add_done_callback(lambda job: _mark(job, key))
    return future


def _mark(job, key):
    """Mark `key` ready once its build `job` has succeeded."""
    if not job.cancelled() and job.exception() is None:
        _READY.add(key)


def build_alternative(robot):
    """
    Build the second path's NLP for `robot` in a worker `ready` for it, once (asynchronously).

    Not at the warm-up: a node that never gets a slow balanced move (and every test
    process) would pay its seconds of CPU at every start. The first slow balanced move of
    a process asks for it (`submit_alternative`); the ones after it get the second path.

    Returns
    -------
    Future or None
        Done when built (None: no worker ready for `robot`).

    """
    current = worker(start=False)
    if current is None or not ready(robot):
        return None
    key = (current.serial, _kind(robot), 'alternative')
    with _WORKER_LOCK:
        pending = _BUILDING.get(key)
        if pending is None:
            try:
                pending = _BUILDING[key] = current.submit(prepare_alternative, robot)
            except RuntimeError:
                return None
            pending.add_done_callback(lambda job: _mark(job, key))
    return pending


# --- run in the worker -----------------------------------------------------------------

def solve_unbalanced(robot, ends, final_time, options, deadline):
    """Return (status, objective, plan) of the task with every counterweight zero."""
    from dataclasses import replace
    import numpy as np
    from .pipeline import solve_plan
    from .problem import Budget, build_problem
    problem = build_problem(robot, ends, final_time, 'fixed', np.zeros(robot.n_cables),
                            options)
    result = solve_plan(problem, Budget(deadline), fastest=False)
    if not result.success:
        return result.status, None, None
    # its system pickles as its arguments (the control law of its limits, rebuilt where
    # it arrives); the coarse solution and the dense samples stay here
    plan = replace(result, coarse_solution=None, _dense=None)
    return result.status, float(result.objective), plan


def solve_alternative(robot, ends, final_time, options, deadline):
    """
    Run the globalisation of a balanced move at ``alternative_coarse_intervals``.

    Returns None, or ``(kind, plan)`` (see `submit_alternative`), the plan without its
    coarse solution and dense samples.
    """
    from dataclasses import replace
    from . import stages
    from .pipeline import solve_extremal
    from .problem import Budget, build_problem
    problem = build_problem(robot, ends, final_time, 'balanced', None, options)
    h = problem.heuristics
    problem = replace(problem, heuristics=replace(
        h, slow_coarse_intervals=h.alternative_coarse_intervals))
    progress = stages.Progress(fastest=False, solve=solve_extremal)
    answer = stages.run_stages(stages.GLOBALISATION, problem, Budget(deadline), progress)
    kind = 'success'
    if answer is None or not answer.success:
        answer, kind = progress.verified, 'verified'
    if answer is None:
        return None
    return kind, replace(answer, coarse_solution=None, _dense=None)


def prepare_alternative(robot):
    """Build the coarse NLP of `solve_alternative` for `robot`; return True."""
    from .problem import Heuristics
    from .stages import prepare_coarse
    prepare_coarse(robot, Heuristics().alternative_coarse_intervals)
    return True


def prepare_unbalanced(robot):
    """Build what the unbalanced solves of `robot` need; return True."""
    from .problem import Heuristics, load_models
    from .stages import prepare_coarse
    load_models(robot)
    prepare_coarse(robot, Heuristics().coarse_intervals)
    return True


def _receive(jobs, waiting):
    """Put the jobs read from `jobs` into the queue `waiting`; None when it closes."""
    while True:
        try:
            waiting.put(pickle.load(jobs))
        except (EOFError, OSError, pickle.UnpicklingError):
            waiting.put(None)
            return


# Jobs of low priority: their solves end at once when another job is waiting (their
# deadline is the plan's, so a burst's next J_unb would otherwise wait for it).
YIELDING = (solve_alternative,)


def main(answer_fd):
    """Serve jobs from stdin until it closes; answers on the file descriptor `answer_fd`."""
    import importlib
    import signal
    # Ctrl-C reaches the whole process group: the planning process decides, the worker
    # ends when its stdin closes
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:            # idle CPU only: the planning process (a node serving goals) comes first
        os.nice(WORKER_NICENESS)
    except OSError:
        pass
    answers = os.fdopen(answer_fd, 'wb')
    waiting = queue.Queue()
    threading.Thread(target=_receive, args=(sys.stdin.buffer, waiting), name='cbp-jobs',
                     daemon=True).start()
    os.dup2(2, 1)       # the native solvers' prints must not reach the protocol
    while True:
        item = waiting.get()
        if item is None:
            return
        job, (module, name, args) = item
        try:
            function = getattr(importlib.import_module(module), name)
            # a job of low priority ends at once when another one comes
            with (stop_when(lambda: not waiting.empty()) if function in YIELDING
                  else nullcontext()):
                value = ('ok', function(*args))
        except Exception as error:      # noqa: B902 - every failure goes back as an answer
            value = ('error', f'{type(error).__name__}: {error}')
        try:
            pickle.dump((job, value), answers)
            answers.flush()
        except (OSError, pickle.PicklingError):
            return
