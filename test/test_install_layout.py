"""
The install is an ament prefix, so that `ros2 run cable_balance_planner planner_node` works.

ros2cli is not available from PyPI, so this tests what `ros2 run` relies on: the ament index
finds the package prefix, and ``<prefix>/lib/cable_balance_planner/planner_node`` is an
executable that starts the node.
"""

import os
import signal
import xml.etree.ElementTree as ElementTree

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from planner_client import check_installed_copy, NodeProcess

PACKAGE = 'cable_balance_planner'


def test_ament_index_finds_the_package():
    prefix = get_package_prefix(PACKAGE)
    assert os.path.isfile(os.path.join(prefix, 'share', 'ament_index', 'resource_index',
                                       'packages', PACKAGE))
    share = get_package_share_directory(PACKAGE)
    assert share == os.path.join(prefix, 'share', PACKAGE)
    manifest = ElementTree.parse(os.path.join(share, 'package.xml')).getroot()
    assert manifest.findtext('name') == PACKAGE
    assert manifest.find('export').findtext('build_type') == 'ament_python'
    depends = {e.text for e in manifest.findall('exec_depend')}
    for key in ('rclpy', 'trajectory_msgs', 'diagnostic_msgs', 'visualization_msgs',
                'nav_msgs', 'std_msgs', 'geometry_msgs', 'rcl_interfaces',
                'builtin_interfaces'):
        assert key in depends, key
    assert os.path.isfile(os.path.join(share, 'config', 'robot.yaml'))


def test_installed_package_is_this_checkout():
    check_installed_copy()


def test_ros2_run_executables_exist():
    lib = os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE)
    for exe in ('planner_node', 'plan'):
        path = os.path.join(lib, exe)
        assert os.path.isfile(path), path
        assert os.access(path, os.X_OK), path


def test_planner_node_starts_from_lib_with_the_installed_config():
    prefix = get_package_prefix(PACKAGE)
    config = os.path.join(get_package_share_directory(PACKAGE), 'config', 'robot.yaml')
    # no namespace: the shipped file's header 'cable_balance_planner:' names the root node
    node = NodeProcess('--params-file', config, '-p', 'record:=false',
                       command=os.path.join(prefix, 'lib', PACKAGE, 'planner_node'))
    try:
        assert node.wait_ready(), node.output()
        rc = node.stop(signal.SIGINT)
    finally:
        node.stop(signal.SIGKILL)
    assert rc == 0, node.output()
    assert 'Traceback' not in node.output()
