"""
ROS-free core of cable_balance_planner: model, optimal control, solver (numpy, scipy, CasADi).

Nothing in this package imports rclpy.
"""

from .indirect.bvp import SolverOptions
from .model.robot import paper_robot, RobotParameters
from .planning.design import design_counterweights, DesignResult
from .planning.fastest import fastest_time
from .planning.pipeline import plan
from .planning.task import plan_task, TaskResult
from .planning.workload import RandomMoves, TaskSpec
from .result import PlanResult, Trajectory

__all__ = ['plan', 'fastest_time', 'PlanResult', 'Trajectory', 'RobotParameters',
           'SolverOptions', 'paper_robot', 'plan_task', 'TaskResult', 'design_counterweights',
           'DesignResult', 'TaskSpec', 'RandomMoves']
