"""
ROS-free core of cable_balance_planner: model, optimal control, solver (numpy, scipy, CasADi).

Nothing in this package imports rclpy.
"""

from .bvp import SolverOptions
from .design import design_counterweights, DesignResult, RandomMoves, TaskSpec
from .planner import fastest_time, plan
from .result import PlanResult, Trajectory
from .robot import paper_robot, RobotParameters
from .task import plan_task, TaskResult

__all__ = ['plan', 'fastest_time', 'PlanResult', 'Trajectory', 'RobotParameters',
           'SolverOptions', 'paper_robot', 'plan_task', 'TaskResult', 'design_counterweights',
           'DesignResult', 'TaskSpec', 'RandomMoves']
