"""
The requests the planner node takes: what each asks for, and the checks before any work.

`parse_task` turns a ``~/goal_pose`` or ``~/plan_request`` message into a `Task`
(waypoints, times, start velocity); `check_limits` refuses one beyond ``max_final_time``
or ``max_samples``; `Request` is a received request on the worker's queue.
"""

from dataclasses import dataclass, field

import numpy as np

from . import messages, replanning, task_messages


@dataclass(frozen=True)
class Task:
    """
    What a request asks for: waypoints and their times from the start.

    ``waypoints[0]`` is None for a goal_pose request: the end of the last plan. Two points
    for one move, K + 1 for a task of K moves (a ~/plan_request of K + 1 > 2 points).
    """

    waypoints: tuple
    times: tuple
    start_velocity: tuple = (0.0, 0.0, 0.0)

    @property
    def duration(self):
        """Return the motion time of the whole task, s."""
        return self.times[-1] - self.times[0]


@dataclass
class Request:
    """A received request: its number, input topic name, message and parsed task."""

    request_id: int
    topic: str
    msg: object
    task: Task = None
    answered: bool = field(default=False, repr=False)


def parse_task(topic, msg, params):
    """
    Return the Task of a request message.

    Raises
    ------
    ValueError
        Saying what is wrong with the message.

    """
    if topic == 'plan_request':
        task_messages.check_moves(msg, params['max_moves'])
    if topic == 'goal_pose':
        return Task((None, messages.parse_goal_pose(msg, params['frame_id'])),
                    (0.0, float(params['final_time'])))
    if task_messages.is_task_request(msg):          # K + 1 > 2 points: a task of K moves
        waypoints, times = task_messages.parse_task_request(msg, params['frame_id'])
        replanning.request_start_velocity(msg, task=True)
        return Task(tuple(waypoints), tuple(np.concatenate([[0.0], np.cumsum(times)])))
    start, goal, final_time = messages.parse_plan_request(msg, params['frame_id'])
    return Task((start, goal), (0.0, final_time),
                tuple(replanning.request_start_velocity(msg)))


def check_limits(task, params):
    """
    Refuse a task beyond ``max_final_time`` or ``max_samples`` (before any work on it).

    Raises
    ------
    ValueError
        Naming the limit, its parameter and the request's value.

    """
    tf, rate = task.duration, params['sample_rate']
    if tf > params['max_final_time']:
        raise ValueError(f'final time {tf:.10g} s exceeds max_final_time '
                         f"{params['max_final_time']:g} s (parameter max_final_time)")
    samples = max(2.0, round(tf * rate) + 1.0)
    if samples > params['max_samples']:
        raise ValueError(f'{samples:.0f} trajectory points (final time {tf:g} s x sample_rate '
                         f"{rate:g} Hz) exceed max_samples {params['max_samples']} "
                         '(parameter max_samples)')
