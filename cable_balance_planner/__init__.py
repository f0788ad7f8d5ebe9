"""
Optimal trajectory planning and counterweight balancing for suspended cable robots.

``from cable_balance_planner import plan`` gives the ROS-free planner (`plan_task` for a
sequence of moves, `design_counterweights` for a workload); the ROS 2 node lives
in ``cable_balance_planner.ros``.
"""

from .core import (design_counterweights, fastest_time, paper_robot, plan, plan_task,
                   PlanResult, RobotParameters, SolverOptions, TaskResult, Trajectory)

__all__ = ['plan', 'fastest_time', 'PlanResult', 'Trajectory', 'RobotParameters',
           'SolverOptions', 'paper_robot', 'plan_task', 'TaskResult', 'design_counterweights']
