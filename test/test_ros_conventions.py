"""
What a ROS user expects of the node, checked across DDS with the installed node.

``~/ready`` (latched Bool, true once the model is loaded), ``~/last_plan_status`` (latched,
depth 1: the newest status only), an integer for a double parameter at run time as at
start-up, the shipped RViz configuration against the node's publishers, and a node
without the ``mcap`` module (record:=false needs none; record:=true says in one line what
to install).
"""

import json
import os
import signal

from cable_balance_planner.ros import node as node_module
from diagnostic_msgs.msg import DiagnosticArray
from planner_client import check_installed_copy, LATCHED_SUB_QOS, NodeProcess, plan_request
from planner_client import PlannerClient, rclpy_context, READY_TIMEOUT, ROOT
import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from std_msgs.msg import Bool
import yaml

NODE = '/cable_balance_planner'
OUTSIDE = (5.0, 5.0, 5.0)           # outside the workspace: an immediate bad request
RVIZ = os.path.join(ROOT, 'rviz', 'planner.rviz')
# RViz display class -> the message type it shows
DISPLAY_TYPES = {'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
                 'rviz_default_plugins/Path': 'nav_msgs/msg/Path'}


@pytest.fixture(scope='module')
def context():
    check_installed_copy()
    with rclpy_context() as ctx:
        yield ctx


@pytest.fixture(scope='module')
def planner():
    process = NodeProcess('-p', 'record:=false')
    yield process
    process.stop()


@pytest.fixture(scope='module')
def client(context, planner):
    c = PlannerClient(context)
    assert c.wait_ready(), 'planner node not ready:\n' + planner.output()
    yield c
    c.destroy()


def late_subscriber(client, kind, topic):
    """Subscribe now (after the messages were published); return the list it fills."""
    got = []
    client.node.create_subscription(kind, f'{NODE}/{topic}', got.append, LATCHED_SUB_QOS)
    return got


def test_ready_is_latched_true_once_the_model_is_loaded(client, planner):
    assert 'ready' in planner.output()
    got = late_subscriber(client, Bool, 'ready')
    assert client.spin_until(lambda: got, 30.0)
    assert [msg.data for msg in got] == [True]


def test_last_plan_status_keeps_only_the_newest_status(client):
    first = client.send('plan_request', plan_request(OUTSIDE, (0.0, 0.0, 0.5), 1.0))
    second = client.send('goal_pose', _goal((6.0, 0.0, 0.5)))
    assert (first.level, second.level) == ('ERROR', 'ERROR')
    newest = second.values['request_id']
    got = late_subscriber(client, DiagnosticArray, 'last_plan_status')
    assert client.spin_until(lambda: got, 30.0)
    client.spin_for(1.0)            # nothing older follows
    assert len(got) == 1
    values = {kv.key: kv.value for kv in got[0].status[0].values}
    assert values['request_id'] == newest
    assert got[0].status[0].message == second.status.message
    # the full history is still on ~/plan_status, oldest first
    history = late_subscriber(client, DiagnosticArray, 'plan_status')
    assert client.spin_until(lambda: len(history) >= 2, 30.0)
    ids = [{kv.key: kv.value for kv in m.status[0].values}['request_id'] for m in history]
    assert ids[-1] == newest and ids.index(first.values['request_id']) < ids.index(newest)


def test_integer_for_a_double_parameter_is_accepted_at_run_time_as_at_start_up(client):
    before = client.get_parameters('final_time')['final_time']
    try:
        (result,) = client.set_parameters({'final_time': 2})    # an INTEGER parameter
        assert result.successful, result.reason
        assert client.get_parameters('final_time') == {'final_time': 2.0}
        (result,) = client.set_parameters({'final_time': -2})
        assert not result.successful and 'final_time' in result.reason
    finally:
        client.set_parameters({'final_time': before})


def test_rviz_configuration_shows_the_nodes_latched_topics(client):
    with open(RVIZ) as stream:
        config = yaml.safe_load(stream)
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == client.get_parameters(
        'frame_id')['frame_id']
    displays = [d for d in manager['Displays'] if 'Topic' in d]
    assert {d['Class'] for d in displays} == set(DISPLAY_TYPES)
    for display in displays:
        topic = display['Topic']['Value']
        assert topic.startswith(f'{NODE}/') and topic.split('/')[-1] in node_module.OUTPUTS
        assert client.spin_until(
            lambda: client.node.get_publishers_info_by_topic(topic), 30.0), topic
        (info,) = client.node.get_publishers_info_by_topic(topic)
        assert info.node_name == 'cable_balance_planner'
        assert info.topic_type == DISPLAY_TYPES[display['Class']]
        # the display subscribes as the node publishes: latched, reliable
        assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert display['Topic']['Durability Policy'] == 'Transient Local'
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert display['Topic']['Reliability Policy'] == 'Reliable'


def test_rviz_configuration_is_installed():
    from ament_index_python.packages import get_package_share_directory

    installed = os.path.join(get_package_share_directory('cable_balance_planner'), 'rviz',
                             'planner.rviz')
    with open(installed) as a, open(RVIZ) as b:
        assert a.read() == b.read()


def _goal(xyz):
    from planner_client import goal_pose
    return goal_pose(xyz)


def _hide_mcap(tmp_path):
    """Return a PYTHONPATH whose ``mcap`` package cannot be imported (as without it)."""
    fake = tmp_path / 'fake' / 'mcap'
    fake.mkdir(parents=True)
    (fake / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'mcap' (hidden)\", name='mcap')\n")
    return str(tmp_path / 'fake')


@pytest.mark.parametrize('record', ['false', 'true'])
def test_node_without_mcap(context, tmp_path, record):
    node = NodeProcess('-p', f'record:={record}', '-p', f'record_dir:={tmp_path / "rec"}',
                       '-r', f'__ns:=/hidden_{record}',
                       env={'PYTHONPATH': _hide_mcap(tmp_path)}, cwd=tmp_path)
    c = PlannerClient(context, node=f'/hidden_{record}/cable_balance_planner',
                      name=f'cbp_hidden_client_{record}')
    try:
        assert c.wait_ready(ready_timeout=READY_TIMEOUT), node.output()
        reply = c.send('plan_request', plan_request(OUTSIDE, (0.0, 0.0, 0.5), 1.0))
        assert reply.level == 'ERROR' and reply.status.message.startswith('bad request')
        assert 'recording' not in reply.values
    finally:
        c.destroy()
        rc = node.stop(signal.SIGINT)
    output = node.output()
    assert rc == 0, output
    assert 'Traceback' not in output, output
    lines = [line for line in output.splitlines() if 'mcap' in line]
    if record == 'false':
        assert lines == [], output
    else:
        assert len(lines) == 1, output
        assert 'the Python package mcap is missing' in lines[0]
        assert 'pip install mcap' in lines[0] and 'record:=false' in lines[0]
    assert not os.path.exists(tmp_path / 'rec')


def test_active_limits_read_the_same_in_plan_status_and_json():
    from cable_balance_planner import plan, RobotParameters
    from cable_balance_planner.core.report import summary
    from cable_balance_planner.ros.messages import format_value, result_values

    for robot in (RobotParameters(), RobotParameters(min_tension=5.0, max_torque=0.95)):
        result = plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, mode='fixed', robot=robot,
                      compare=False)
        assert result.success, result.message
        text = format_value(result_values(result)['active_limits'])
        assert json.loads(text) == summary(result)['active_limits']
    assert json.loads(text), 'the limited plan has active limits'
