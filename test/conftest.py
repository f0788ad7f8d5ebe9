"""
Test-session environment: DDS stays on loopback, on a domain of this session's own.

Every test that starts a ROS 2 process (in this interpreter or as a subprocess, which
inherits os.environ) runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (forced: no DDS
traffic leaves the machine) and the ROS_DOMAIN_ID of the user's environment, or, when none
is set, a random one chosen once per session, so parallel test runs do not cross-talk
(`cable_balance_planner.ros.environment`). This module is imported by pytest before any
test module, so the variables are set before rclpy is ever imported.
"""

import os
import tempfile

from cable_balance_planner.ros.environment import loopback_environment

loopback_environment()
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='cbp_ros_log_'))

# The direct oracle remembers its answers for this session: several modules ask it the same
# problem (the floor task of test_direct_reference_limits.py and test_limits_crosscheck.py,
# 18 s each), and IPOPT would give the same answer again.
import direct_reference  # noqa: E402, I100 (after the environment above)

direct_reference.REMEMBER = True
