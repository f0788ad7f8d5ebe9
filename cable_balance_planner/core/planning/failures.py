"""A numerical failure inside a solve (overflow, a singular matrix) as a failed PlanResult."""

import numpy as np

from ..result import PlanResult


def numerical_failure(robot, start, goal, final_time, mode, counterweights, error):
    """
    Return the failed PlanResult of a solve that raised `error` (status ``numerical_error``).

    Parameters
    ----------
    robot : RobotParameters
        The robot of the request.
    start, goal : ndarray, shape (3,)
        End-effector positions of the request, m.
    final_time : float
        Motion time of the request, s.
    mode : str
        'balanced' or 'fixed'.
    counterweights : ndarray, shape (n,) or None
        The fixed-mode masses of the request.
    error : Exception
        An ArithmeticError (OverflowError, FloatingPointError, ZeroDivisionError) or a
        numpy LinAlgError raised inside the solve.

    """
    return PlanResult(success=False, status='numerical_error',
                      message=f'numerical failure in the solve: {type(error).__name__}: '
                              f'{" ".join(str(error).split())[:200]}',
                      mode=mode, start=np.array(start, dtype=float),
                      goal=np.array(goal, dtype=float), final_time=float(final_time),
                      robot=robot,
                      counterweights=None if counterweights is None else
                      np.array(counterweights, dtype=float))
