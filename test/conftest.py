"""
Test-session environment: DDS stays on loopback, on a domain of this session's own.

Every test that starts a ROS 2 process (in this interpreter or as a subprocess, which
inherits os.environ) runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random
ROS_DOMAIN_ID chosen once per session, so parallel test runs do not cross-talk and no DDS
traffic leaves the machine. This module is imported by pytest before any test module, so
the variables are set before rclpy is ever imported.
"""

import os
import random
import sys
import tempfile

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='cbp_ros_log_'))

# The direct oracle remembers its answers for this session: several modules ask it the same
# problem (the floor task of test_direct_reference_limits.py and test_limits_crosscheck.py,
# 18 s each), and IPOPT would give the same answer again.
import direct_reference  # noqa: E402, I100 (after the environment above)

direct_reference.REMEMBER = True
