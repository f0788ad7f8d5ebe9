"""
The boundary conditions of one move: where it starts, how fast, and where it ends at rest.

The paper's motions are rest-to-rest (eq. 29: X(0) = X_0, X_dot(0) = 0, X(tf) = X_f,
X_dot(tf) = 0). A robot that is already moving when a new plan starts it (a goal received
during a motion, planned from the state the running trajectory will have) starts with a
velocity instead: X_dot(0) = v_0. `Ends` holds the three vectors, so that every stage of
the planner passes one object and a new boundary condition is one new field.
"""

from dataclasses import dataclass, field

import numpy as np


def _rest():
    return np.zeros(3)


@dataclass(frozen=True)
class Ends:
    """
    Boundary conditions of a move: X(0) = start, X_dot(0) = start_velocity, X(tf) = goal.

    The move ends at rest: X_dot(tf) = 0 (eq. 29).

    Attributes
    ----------
    start, goal : ndarray, shape (3,)
        End-effector positions at t = 0 and t = tf, m.
    start_velocity : ndarray, shape (3,)
        End-effector velocity at t = 0, m/s (default: rest).

    """

    start: np.ndarray
    goal: np.ndarray
    start_velocity: np.ndarray = field(default_factory=_rest)

    @property
    def at_rest(self):
        """Return whether the move starts at rest (the paper's rest-to-rest problem)."""
        return not np.any(self.start_velocity)
