"""
Optimal trajectory planning and counterweight balancing for suspended cable robots.

``from cable_balance_planner import plan`` gives the ROS-free planner; the ROS 2 node lives
in ``cable_balance_planner.ros``.
"""

from .core import (fastest_time, paper_robot, plan, PlanResult, RobotParameters,
                   SolverOptions, Trajectory)

__all__ = ['plan', 'fastest_time', 'PlanResult', 'Trajectory', 'RobotParameters', 'SolverOptions',
           'paper_robot']
