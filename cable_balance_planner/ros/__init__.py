"""
The thin ROS 2 layer of cable_balance_planner, on top of the ROS-free core.

``node`` runs the rclpy node ``cable_balance_planner``; ``params`` declares and validates
its parameters; ``messages`` holds the pure conversions between plan results and ROS
messages; ``recorder`` writes rosbag2-compatible MCAP bags; ``replay`` plays them back and
re-plans them.
"""
