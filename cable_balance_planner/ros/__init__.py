"""
The thin ROS 2 layer of cable_balance_planner: the node, its parameters, message conversion.

``node`` runs the rclpy node ``cable_balance_planner``; ``messages`` holds the pure
conversions between plan results and ROS messages; ``params`` the parameter declarations
and their validation.
"""
