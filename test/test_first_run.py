"""
A newcomer's first run and the package as ROS users expect it, without a ROS graph.

The DDS environment of the tests and the demo (a ROS_DOMAIN_ID that is set is kept), the
package files (LICENSE, package.xml, the colcon layout: each executable once), and the
small inconsistencies of issue 22: no ``-0.00``, a malformed task under ``--replan``, a
workload region with the other region's fields, and the figures' legends and floor.
"""

import os
import random
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from cable_balance_planner.core.planning.workload import parse_workload
from cable_balance_planner.core.report import fixed
from cable_balance_planner.ros.environment import DOMAIN_RANGE, loopback_environment
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TEST_DIR = os.path.join(ROOT, 'test')


def _executables():
    """Return ros2 run name -> console script of setup.py's EXECUTABLES."""
    with open(os.path.join(ROOT, 'setup.py')) as stream:
        pairs = re.findall(r"'(cable-balance-[a-z]+)': \('([a-z_]+)'", stream.read())
    assert pairs
    return {exe: script for script, exe in pairs}


EXECUTABLES = _executables()


# --- the DDS environment -------------------------------------------------------------------

@pytest.mark.parametrize('given, kept', [('153', True), ('0', True), ('', False), (None, False)])
def test_a_domain_that_is_set_is_kept_and_loopback_is_forced(given, kept):
    environ = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': '10.0.0.1'}
    if given is not None:
        environ['ROS_DOMAIN_ID'] = given
    loopback_environment(environ, random.Random(3))
    assert environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in environ
    if kept:
        assert environ['ROS_DOMAIN_ID'] == given
    else:
        assert DOMAIN_RANGE[0] <= int(environ['ROS_DOMAIN_ID']) <= DOMAIN_RANGE[1]
    assert environ['AMENT_PREFIX_PATH'] == sys.prefix


def _session_domain(env):
    """Return the ROS_DOMAIN_ID that conftest.py sets for a test session in `env`."""
    code = ('import os, conftest; print(os.environ["ROS_DOMAIN_ID"], '
            'os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"])')
    done = subprocess.run([sys.executable, '-c', code], cwd=TEST_DIR, env=env,
                          capture_output=True, text=True, timeout=300, check=True)
    return done.stdout.split()


def test_the_test_session_keeps_the_users_domain():
    env = dict(os.environ, ROS_DOMAIN_ID='177', ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    assert _session_domain(env) == ['177', 'LOCALHOST']
    env.pop('ROS_DOMAIN_ID')
    domain, scope = _session_domain(env)
    assert DOMAIN_RANGE[0] <= int(domain) <= DOMAIN_RANGE[1] and scope == 'LOCALHOST'


def test_a_pip_venv_sets_ament_prefix_path_for_ros2cli():
    """The installed .pth file: every Python of the venv finds the venv's ament index."""
    env = {k: v for k, v in os.environ.items() if k != 'AMENT_PREFIX_PATH'}
    code = 'import os; print(os.environ.get("AMENT_PREFIX_PATH"))'
    done = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=60, check=True)
    assert done.stdout.strip() == sys.prefix
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=dict(env, AMENT_PREFIX_PATH='/opt/ros/jazzy'), timeout=60)
    assert done.stdout.strip() == '/opt/ros/jazzy'        # a set one is kept


# --- the package files ---------------------------------------------------------------------

def test_license_and_manifest_are_those_of_a_ros_package():
    with open(os.path.join(ROOT, 'LICENSE')) as stream:
        text = stream.read()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    assert 'END OF TERMS AND CONDITIONS' in text          # the full text
    manifest = ElementTree.parse(os.path.join(ROOT, 'package.xml')).getroot()
    assert manifest.findtext('license') == 'Apache-2.0'
    depends = [e.text for e in manifest.findall('exec_depend')]
    assert not [d for d in depends if d.startswith('rmw_')], depends    # no RMW pinned
    assert manifest.find('maintainer').get('email')
    # every runtime requirement of setup.py has a rosdep key here or a comment naming it
    with open(os.path.join(ROOT, 'package.xml')) as stream:
        xml_text = stream.read()
    keys = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'casadi': 'casadi-pip',
            'PyYAML': 'python3-yaml', 'mcap': None}
    for requirement, key in keys.items():
        if key is None:
            assert f'{requirement} (' in xml_text and 'PyPI' in xml_text, requirement
        else:
            assert key in depends, requirement


def test_colcon_install_puts_each_executable_once_under_the_documented_names(tmp_path):
    """Install as colcon's ament_python build does (setup.py install into a prefix)."""
    src = tmp_path / 'src'
    src.mkdir()
    for name in ('setup.py', 'setup.cfg', 'package.xml', 'LICENSE'):
        shutil.copy(os.path.join(ROOT, name), src)
    for name in ('cable_balance_planner', 'config', 'resource', 'rviz'):
        shutil.copytree(os.path.join(ROOT, name), src / name,
                        ignore=shutil.ignore_patterns('__pycache__'))
    prefix = tmp_path / 'install'
    subprocess.run([sys.executable, 'setup.py', '-q', 'egg_info', '--egg-base',
                    str(tmp_path), 'build', 'install', '--prefix', str(prefix), '--record',
                    str(tmp_path / 'record.txt'), '--single-version-externally-managed'],
                   cwd=src, check=True, capture_output=True, timeout=600)
    lib = prefix / 'lib' / 'cable_balance_planner'
    assert sorted(os.listdir(lib)) == sorted(EXECUTABLES)       # `ros2 pkg executables`
    assert sorted(os.listdir(prefix / 'bin')) == sorted(EXECUTABLES.values())    # on PATH
    for name in EXECUTABLES:
        assert os.access(lib / name, os.X_OK)
    share = prefix / 'share' / 'cable_balance_planner'
    assert (share / 'rviz' / 'planner.rviz').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'cable_balance_planner').is_file()


# --- inconsistencies -----------------------------------------------------------------------

@pytest.mark.parametrize('value, spec, text', [
    (-0.001, '.2f', '0.00'), (-1e-12, '.4f', '0.0000'), (-0.004, '.2f', '0.00'),
    (-0.006, '.2f', '-0.01'), (0.0, '.2f', '0.00'), (-2.5, '.1f', '-2.5'),
    (float('-inf'), '.2f', '-inf'), (float('nan'), '.2f', 'nan'), (-0.5, '.0f', '0')])
def test_no_minus_zero_in_printed_numbers(value, spec, text):
    assert fixed(value, spec) == text


def test_the_result_table_prints_no_minus_zero():
    from cable_balance_planner import plan
    from cable_balance_planner.core.report import format_table

    result = plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, mode='fixed', compare=False)
    assert result.success
    result.min_tension = result.min_tension.copy()
    result.min_tension[1] = -3e-9           # a tension a rounding below the limit 0 N
    table = format_table(result)
    assert 'T2 = 0.00 N' in table
    assert not re.search(r'(^|[\s=(\[,])-0\.0+(?!\d)', table), table     # no -0.00 anywhere


@pytest.mark.parametrize('workload, message', [
    ({'region': 'hull', 'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 0.3, 1.0]}},
     'workload: box: given with region hull'),
    ({'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 0.3, 1.0]}},
     'workload: box: given with region hull (the default)'),
    ({'region': 'box', 'margin': 0.1,
      'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 0.3, 1.0]}},
     'workload: margin: only for region hull'),
])
def test_a_region_with_the_other_regions_fields_is_refused(workload, message):
    document = {'workload': {'moves': 3, 'final_time': [1.0, 1.5], **workload}}
    with pytest.raises(ValueError, match=f'^{re.escape(message)}'):
        parse_workload(document, 'w.yaml')


def test_replan_lists_a_malformed_task_as_a_bad_request():
    from cable_balance_planner.ros.replan import classify, Recorded, Request, SKIPPED

    refused = Recorded(ok=False, message='bad request: point 3 of the task is outside the '
                                         'workspace')
    task = Request('/cable_balance_planner/plan_request', [0.0, 0.0, 0.5], task=True,
                   recorded=refused)
    assert classify(task) == 'malformed'
    assert SKIPPED['malformed'][1] == 'bad request'
    planned = Request('/cable_balance_planner/plan_request', [0.0, 0.0, 0.5], task=True,
                      recorded=Recorded(ok=True, message='planned'))
    assert classify(planned) == 'task'
