"""
The worker process that solves J_unb on the second core while balanced mode solves.

What a user relies on: the unbalanced effort (and the certified gap) of a balanced plan
is the project's own fixed-mode optimum of the task, whichever process solved it; a
script without a ``__main__`` guard is not run a second time; the worker goes when its
planning process goes, even killed; a dead worker costs an answer nothing; a balanced
request that verified no plan in its budget gets the worker's unbalanced plan.
"""

from dataclasses import replace
import os
import signal
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

from cable_balance_planner import plan
from cable_balance_planner.core.model.robot import paper_robot
from cable_balance_planner.core.planning import pipeline, worker
from cable_balance_planner.core.planning.pipeline import unbalanced_answer
from cable_balance_planner.core.planning.problem import (Budget, build_problem, check_request,
                                                         Heuristics, make_options)
from cable_balance_planner.core.result import PlanResult
import numpy as np
import pytest

# A slow balanced move (tf > 2 s: the gap is wanted even without compare).
TASK = ((0.1877, -0.0979, 0.5931), (0.2294, -0.4108, 0.9), 4.0)
# A slow balanced move (task 11 of the slow-move benchmark, tf 11.7 s).
SLOW_TASK = ((-0.2039, 0.0962, 1.1731), (0.5607, -0.0322, 1.4486), 11.714)


def _alive(pid):
    """Whether process `pid` exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(')')[-1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def _wait_gone(pid, seconds=10.0):
    """Return whether process `pid` ended within `seconds`."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_job_runs_in_another_process():
    future = worker.submit(os.getpid)
    assert future is not None, 'no worker on a machine with two cores'
    assert future.result(timeout=60) != os.getpid()


def test_a_plan_never_starts_the_worker_and_uses_it_once_warm(monkeypatch):
    worker.shutdown()
    start, goal, tf = TASK
    plan(start, goal, tf, time_budget=10.0)
    assert worker.worker(start=False) is None
    assert worker.warm(paper_robot()).result(timeout=120) is True
    assert worker.ready(paper_robot())
    assert not worker.ready(paper_robot().without_limits())   # another kind of robot


def test_the_unbalanced_effort_is_the_fixed_mode_optimum(monkeypatch):
    assert worker.warm(paper_robot()).result(timeout=120) is True
    futures = []
    submit = worker.submit_unbalanced

    def spy(*args):
        futures.append(submit(*args))
        return futures[-1]
    monkeypatch.setattr(worker, 'submit_unbalanced', spy)
    start, goal, tf = TASK
    balanced = plan(start, goal, tf, time_budget=10.0)
    assert balanced.success, balanced.message
    assert futures and futures[0] is not None and futures[0].done()   # the worker's J_unb
    fixed = plan(start, goal, tf, mode='fixed', compare=False, time_budget=10.0)
    assert fixed.success, fixed.message
    assert balanced.objective_unbalanced == pytest.approx(fixed.objective, rel=1e-8)
    assert balanced.balance_gap == pytest.approx(balanced.objective / fixed.objective,
                                                 rel=1e-8)


def test_a_dead_worker_fails_its_jobs_and_the_plan_still_compares():
    job = worker.submit(time.sleep, 30.0)
    pid = worker.worker().process.pid
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(RuntimeError, match='ended'):
        job.result(timeout=10)
    start, goal, tf = TASK
    result = plan(start, goal, tf, time_budget=10.0)     # a new worker, or none
    assert result.success and result.objective_unbalanced is not None, result.message
    assert worker.worker().process.pid != pid


def test_no_worker_when_switched_off(monkeypatch):
    monkeypatch.setenv(worker.DISABLE_ENV, '1')
    assert worker.submit(os.getpid) is None
    start, goal, tf = TASK
    result = plan(start, goal, tf, time_budget=10.0)     # J_unb solved here
    assert result.success and result.objective_unbalanced is not None, result.message


def _script(tmp_path, body):
    """Write a user script without a __main__ guard; return its path."""
    path = tmp_path / 'user_script.py'
    path.write_text(textwrap.dedent(body))
    return path


def test_a_script_without_a_main_guard_runs_once(tmp_path):
    path = _script(tmp_path, """
        import os
        from cable_balance_planner.core.planning import worker
        print('top level ran', flush=True)
        print('worker pid differs:', worker.submit(os.getpid).result(timeout=60) != os.getpid())
    """)
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.count('top level ran') == 1, out
    assert 'worker pid differs: True' in out, out


@pytest.mark.parametrize('how', ['exit', 'killed'])
def test_the_worker_ends_with_its_process(tmp_path, how):
    path = _script(tmp_path, """
        import sys, time
        from cable_balance_planner.core.planning import worker
        print(worker.worker().process.pid, flush=True)
        if sys.argv[1] == 'killed':
            time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, str(path), how], stdout=subprocess.PIPE,
                              text=True)
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        if how == 'killed':
            parent.kill()
        parent.wait(timeout=30)
        assert _wait_gone(pid), f'worker {pid} outlived its process ({how})'
    finally:
        parent.kill()
        parent.wait()


def test_the_answer_does_not_wait_past_the_deadline():
    future = worker.submit(time.sleep, 3.0)
    t0 = time.perf_counter()
    assert unbalanced_answer(future, t0 + 0.2) == ('time_budget', None, None)
    assert time.perf_counter() - t0 < 2.5
    future.result(timeout=30)       # the worker is free again for the next tests


def test_a_balanced_request_without_a_verified_plan_gets_the_unbalanced_optimum():
    """The anytime answer is a plan: the worker's unbalanced optimum, gap 1, 'approximate'."""
    robot = paper_robot()
    assert worker.warm(robot).result(timeout=120) is True
    start, goal, tf = TASK
    ends, tf, _ = check_request(robot, start, goal, tf, 'balanced', None, None)
    problem = build_problem(robot, ends, tf, 'balanced', None, make_options({}))
    future = worker.submit_unbalanced(problem, time.perf_counter() + 30.0)
    assert future is not None
    failed = PlanResult(success=False, status='time_budget', message='no convergence within '
                        'the time budget', mode='balanced', start=problem.start,
                        goal=problem.goal, final_time=tf, robot=robot, counterweights=None)
    budget = Budget.of(2.0)
    answer = pipeline.unbalanced_fallback(failed, problem, Budget(time.perf_counter() + 30.0),
                                          future)    # waits for the answer, not the deadline
    assert answer.status == 'approximate' and not answer.success and answer.has_plan
    assert answer.mode == 'balanced' and not np.any(answer.counterweights)
    assert 'every counterweight zero' in answer.message
    fixed = plan(start, goal, tf, mode='fixed', compare=False, time_budget=10.0)
    assert answer.objective == pytest.approx(fixed.objective, rel=1e-8)
    # a plan of this process: it samples, and ends at rest at the goal
    end = answer.sample(3)
    np.testing.assert_allclose(end.X[:, -1], goal, atol=1e-6)
    np.testing.assert_allclose(end.X_dot[:, -1], 0.0, atol=1e-6)
    pipeline.certify(answer, problem, budget, future)
    assert answer.balance_gap == pytest.approx(1.0, rel=1e-12)
    assert answer.status == 'approximate'


def test_no_fallback_without_the_workers_plan():
    failed = PlanResult(success=False, status='time_budget', message='no convergence',
                        mode='balanced', start=np.zeros(3), goal=np.zeros(3), final_time=1.0,
                        robot=paper_robot(), counterweights=None)
    job = worker.submit(time.sleep, 3.0)      # not the answer by the deadline
    problem = SimpleNamespace(heuristics=Heuristics(), options=make_options({'time_budget': 0.5}),
                              system=None)
    assert pipeline.unbalanced_fallback(failed, problem, Budget(time.perf_counter()),
                                        job) is failed
    job.result(timeout=30)


def test_the_workers_plan_keeps_the_control_law_of_its_limits():
    """Torques of the worker's plan where a limit is active: its own law, not the free one."""
    start, goal, tf = (-0.2, -0.1, 0.6), (0.3, 0.2, 1.2), 1.0
    free = plan(start, goal, tf, mode='fixed', compare=False)
    peak = float(np.max(np.abs(free.sample(201).tau)))
    robot = replace(paper_robot(), max_torque=0.8 * peak)     # active on two cables
    assert worker.warm(robot).result(timeout=300) is True
    ends, tf, _ = check_request(robot, start, goal, tf, 'balanced', None, None)
    problem = build_problem(robot, ends, tf, 'balanced', None, make_options({}))
    status, objective, answer = worker.submit_unbalanced(
        problem, time.perf_counter() + 60.0).result(timeout=120)
    assert status == 'success' and answer is not None
    here = plan(start, goal, tf, mode='fixed', robot=robot, compare=False, time_budget=60.0)
    assert here.success and here.active_limits, here.message
    assert objective == pytest.approx(here.objective, rel=1e-8)
    theirs, ours = answer.sample(201), here.sample(201)
    assert np.max(np.abs(theirs.tau)) <= 0.8 * peak + 1e-6
    np.testing.assert_allclose(theirs.tau, ours.tau, atol=1e-6)


def test_a_slow_move_whose_own_path_fails_gets_the_second_cores_plan(monkeypatch):
    """The second path (another coarse resolution, on the worker) answers for the first."""
    robot = paper_robot()
    assert worker.wait_ready(robot)
    start, goal, tf = SLOW_TASK

    own = pipeline.solve_extremal
    calls = []

    def fails_first(problem, budget, fastest=True):
        """Find nothing on the pipeline's own path (the checks after it solve as usual)."""
        calls.append(problem.mode)
        if len(calls) > 1:
            return own(problem, budget, fastest=fastest)
        return PlanResult(success=False, status='time_budget', message='no convergence',
                          mode='balanced', start=problem.start, goal=problem.goal,
                          final_time=problem.final_time, robot=robot, counterweights=None)
    monkeypatch.setattr(pipeline, 'solve_extremal', fails_first)
    result = plan(start, goal, tf, robot=robot, compare=False, time_budget=10.0)
    assert result.has_plan, result.message
    assert np.all(result.counterweights > 0.5)      # balanced, not the unbalanced fallback
    assert result.balance_gap is not None and result.balance_gap < 0.05, result.message
    # a plan of this process: its J is that of its sampled torques, it rests at the goal
    tr = result.sample(4001)
    effort = np.sum(tr.tau ** 2, axis=0)
    J = float(np.sum((effort[1:] + effort[:-1]) * np.diff(tr.t)) / 2.0)
    assert J == pytest.approx(result.objective, rel=1e-4)
    end = result.sample(3)
    np.testing.assert_allclose(end.X[:, -1], goal, atol=1e-6)


def test_the_second_path_gives_way_to_the_next_job():
    """A job waiting behind the second path ends it at once (the next request's J_unb)."""
    robot = paper_robot()
    assert worker.wait_ready(robot)
    start, goal, tf = SLOW_TASK
    ends, tf, _ = check_request(robot, start, goal, tf, 'balanced', None, None)
    problem = build_problem(robot, ends, tf, 'balanced', None, make_options({}))
    alone = worker.submit_alternative(problem, time.perf_counter() + 60.0).result(timeout=120)
    assert alone is not None and alone[0] in ('success', 'verified'), alone
    assert alone[1].sol is not None and np.all(alone[1].counterweights > 0.5)
    cut = worker.submit_alternative(problem, time.perf_counter() + 60.0)
    behind = worker.submit(os.getpid)
    assert cut.result(timeout=120) is None      # stopped before its first plan
    assert behind.result(timeout=120) == worker.worker().process.pid
    # a plan that has answered ends its second path the same way
    answered = worker.submit_alternative(problem, time.perf_counter() + 60.0)
    worker.end_second_path(answered)
    assert answered.result(timeout=120) is None


def test_the_second_path_is_built_for_the_first_slow_move_not_at_the_warm_up():
    worker.shutdown()
    robot = paper_robot()
    assert worker.warm(robot).result(timeout=120) is True
    assert worker.ready(robot) and not worker.ready(robot, alternative=True)
    start, goal, tf = SLOW_TASK
    first = plan(start, goal, tf, robot=robot, compare=False, time_budget=10.0)
    assert first.has_plan, first.message
    pending = worker.build_alternative(robot)       # the one the plan asked for
    assert pending is not None and pending.result(timeout=300) is True
    assert worker.wait_ready(robot)
