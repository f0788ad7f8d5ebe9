"""
The environment of the ROS 2 processes that this package's scripts and tests start.

DDS stays on this machine's loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, forced,
and no ``ROS_STATIC_PEERS``), on the user's ``ROS_DOMAIN_ID`` when one is set, else on a
random domain (`DOMAIN_RANGE`), so that parallel runs do not cross-talk. ``AMENT_PREFIX_PATH``
is set to this interpreter's prefix when it is unset (a pip venv is an ament prefix).
Imports no rclpy: call `loopback_environment` before anything imports it.
"""

import os
import random
import sys

#: The domains drawn when ``ROS_DOMAIN_ID`` is unset (inclusive).
DOMAIN_RANGE = (1, 100)


def loopback_environment(environ=None, rng=None):
    """
    Set the DDS variables of `environ` (default ``os.environ``) as the module docstring says.

    Parameters
    ----------
    environ : dict, optional
        The environment to change in place.
    rng : random.Random, optional
        Draws the domain (default ``random.SystemRandom()``).

    Returns
    -------
    dict
        `environ`.

    """
    environ = os.environ if environ is None else environ
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    environ.pop('ROS_STATIC_PEERS', None)
    if not environ.get('ROS_DOMAIN_ID', '').strip():
        environ['ROS_DOMAIN_ID'] = str((rng or random.SystemRandom()).randint(*DOMAIN_RANGE))
    if not environ.get('AMENT_PREFIX_PATH'):
        environ['AMENT_PREFIX_PATH'] = sys.prefix
    return environ
