"""
One parameters file, one validation: the node and the offline CLI read it alike.

The same files go to the installed node (``--ros-args --params-file F``) and to
``cable-balance-plan --config F``; each refused file gives the same one-line message (after
the program's name) and exit code 2 from both, each accepted file the same robot.
"""

import io
import json
import math
import os
import re
import subprocess

from cable_balance_planner.core.model.robot import RobotParameters
from cable_balance_planner.core.planning import config
from cable_balance_planner.core.planning.pipeline import plan
from planner_client import executable, NodeProcess, PlannerClient, rclpy_context
import pytest

START, GOAL, TF = [0.5, -0.3, 1.1], [0.2, 0.3, 0.9], 1.0
PLAN_ARGS = ['--start', *map(str, START), '--goal', *map(str, GOAL), '--final-time', str(TF),
             '--json', '--no-compare', '--samples', '2']
MALFORMED = 'cable_balance_planner:\n  ros__parameters:\n    robot: [1, 2\n'

# name, file text (None: no such file), message after 'PROGRAM: error: ' ({path}: the file)
REFUSED = [
    ('typo', 'cable_balance_planner:\n  ros__parameters:\n    robot:\n      side_lenght: 2.0\n',
     'config {path}: unknown parameter robot.side_lenght (did you mean robot.side_length?)'),
    ('two typos', '/**:\n  ros__parameters:\n    robot: {masss: 3.0}\n    mdoe: fixed\n',
     'config {path}: unknown parameters robot.masss (did you mean robot.mass?), mdoe (did '
     'you mean mode?)'),
    ('missing file', None, 'cannot read config {path}: No such file or directory'),
    ('malformed YAML', MALFORMED,
     "config {path} is not valid YAML: line 4, column 1: expected ',' or ']', but got "
     "'<stream end>' (while parsing a flow sequence)"),
    ('no section for the node', 'other_node:\n  ros__parameters:\n    robot: {mass: 3.0}\n',
     "config {path} must hold 'cable_balance_planner: ros__parameters: ...' (or the header "
     "'/cable_balance_planner:' or '/**:')"),
    ('mixed array', '/cable_balance_planner:\n  ros__parameters:\n    robot:\n'
     '      anchors: [-1, -1, 1.5, 1, -1, 1.5, 0, 1, 1.5]\n',
     'config {path}: robot.anchors must not mix integers and floats (a ROS 2 array holds one '
     'type): write 1.0, not 1'),
    ('bad value', '/**:\n  ros__parameters:\n    robot: {mass: -4}\n',
     'config {path}: robot.mass must be from 0.001 to 10000 kg, got -4'),
    # issue 23: the node started, never planned and never said so (an overflow in its
    # warm-up); every number of the file has a physically meaningful range
    ('mass 1e300', '/**:\n  ros__parameters:\n    robot: {mass: 1.0e300}\n',
     'config {path}: robot.mass must be from 0.001 to 10000 kg, got 1e+300'),
    ('initial_nodes', '/**:\n  ros__parameters:\n    solver: {initial_nodes: 100000}\n',
     'config {path}: solver.initial_nodes must be from 3 to 2000 nodes, got 100000'),
]
# name, file text: each gives mass 4 kg and max_torque 100 N m (1e2).
ACCEPTED = [
    ('integer for float, /**',
     '/**:\n  ros__parameters:\n    robot: {mass: 4, max_torque: 100}\n'),
    ('/cable_balance_planner', '/cable_balance_planner:\n  ros__parameters:\n    robot:\n'
     '      mass: 4.0\n      max_torque: 1e2\n'),
    ('cable_balance_planner, other nodes ignored, later sections override',
     'other_node:\n  ros__parameters: {speed: 3}\ncable_balance_planner:\n  ros__parameters:\n'
     '    robot: {mass: 2.0, max_torque: [100.0, 100.0, 100.0]}\n/**:\n  ros__parameters:\n'
     '    robot: {mass: 4.0}\n    use_sim_time: false\n'),
]


def _write(tmp_path, text):
    path = tmp_path / 'robot.yaml'
    if text is not None:
        path.write_text(text)
    return str(path)


def _node(path, tmp_path, *extra):
    return subprocess.run([executable(), '--ros-args', '--params-file', path, '-p',
                           f'record_dir:={tmp_path / "recordings"}', *extra],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ))


@pytest.mark.parametrize('name, text, message', REFUSED, ids=[c[0] for c in REFUSED])
def test_refused_file_is_one_line_exit_2_from_node_and_cli(tmp_path, name, text, message):
    path = _write(tmp_path, text)
    expected = message.format(path=path)
    with pytest.raises(ValueError, match=f'^{re.escape(expected)}$'):
        config.load_config(path)
    cli = subprocess.run([executable('cable-balance-plan'), *PLAN_ARGS, '--config', path],
                         capture_output=True, text=True, timeout=60)
    assert (cli.returncode, cli.stdout, cli.stderr) == (
        2, '', f'cable-balance-plan: error: {expected}\n')
    node = _node(path, tmp_path)
    assert (node.returncode, node.stdout, node.stderr) == (
        2, '', f'cable-balance-planner: error: {expected}\n')
    assert not os.path.exists(tmp_path / 'recordings')     # nothing started, nothing written


def test_rcl_refusal_is_one_line_too(tmp_path):
    """What only rcl refuses (a mixed array in another node's section) is one line too."""
    path = _write(tmp_path, 'other_node:\n  ros__parameters:\n    x: [1, 2.5]\n'
                            '/**:\n  ros__parameters:\n    robot: {mass: 3.0}\n')
    node = _node(path, tmp_path)
    assert node.returncode == 2 and node.stdout == ''
    assert node.stderr == (
        'cable-balance-planner: error: invalid ROS arguments: Failed to parse ROS arguments: '
        f"Couldn't parse params file: '--params-file {path}'. Error: Sequence should be of "
        "same type. Value type 'double' do not belong at line_num 3\n")


@pytest.fixture(scope='module')
def reference_objective():
    robot = RobotParameters(mass=4.0, max_torque=100.0)
    result = plan(START, GOAL, TF, robot=robot, compare=False)
    assert result.success
    return result.objective


@pytest.mark.parametrize('name, text', ACCEPTED, ids=[c[0] for c in ACCEPTED])
def test_accepted_file_gives_the_same_robot_to_node_and_cli(tmp_path, name, text,
                                                            reference_objective):
    path = _write(tmp_path, text)
    loaded = config.load_config(path)
    assert loaded.robot.mass == 4.0 and loaded.robot.max_torque == (100.0,) * 3
    cli = subprocess.run([executable('cable-balance-plan'), *PLAN_ARGS, '--config', path],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0 and cli.stderr == ''
    assert json.loads(cli.stdout)['objective'] == pytest.approx(reference_objective,
                                                                rel=1e-9)
    node = NodeProcess('--params-file', path, '-p', 'record:=false', '-p', 'final_time:=2')
    try:
        with rclpy_context() as context:
            client = PlannerClient(context)
            try:
                assert client.wait_ready(), node.output()
                got = client.get_parameters('robot.mass', 'robot.max_torque', 'final_time')
            finally:
                client.destroy()
        assert got['robot.mass'] == 4.0 and isinstance(got['robot.mass'], float)
        assert got['robot.max_torque'] in (100.0, [100.0] * 3)
        assert got['final_time'] == 2.0 and isinstance(got['final_time'], float)   # -p 2
    finally:
        assert node.stop() == 0, node.output()
    assert 'error' not in node.output().lower()


# --- the shared reader, in-process ---------------------------------------------------------

@pytest.mark.parametrize('header, applies', [
    ('/**', True), ('/*', True), ('cable_balance_planner', True),
    ('/cable_balance_planner', True), ('/**/cable_balance_planner', True),
    ('/*/cable_balance_planner', False), ('/ns/cable_balance_planner', False),
    ('other', False), ('/**/other', False),
])
def test_headers_match_as_rclpy_matches_them(header, applies):
    """The same headers rclpy applies to a node /cable_balance_planner (checked by hand)."""
    text = f"'{header}':\n  ros__parameters:\n    robot: {{mass: 4.5}}\n"
    if applies:
        assert config.config_from_yaml_text(text).robot.mass == 4.5
    else:
        with pytest.raises(ValueError, match='must hold'):
            config.config_from_yaml_text(text)


def test_namespaced_node_reads_its_own_section():
    text = ('/robot1/cable_balance_planner:\n  ros__parameters:\n    robot: {mass: 4.5}\n'
            '/cable_balance_planner:\n  ros__parameters:\n    robot: {mass: 9.0}\n')
    params = config.params_from_yaml_text(text, node='/robot1/cable_balance_planner')
    assert params == {'robot.mass': 4.5}
    from cable_balance_planner.ros.params import ros_argument_files
    assert ros_argument_files(['x', '--ros-args', '-r', '__ns:=/robot1', '--params-file',
                               'a.yaml', '--', '--params-file', 'not-ros.yaml']) == (
        ['a.yaml'], '/robot1/cable_balance_planner')


def test_namespaced_node_refuses_a_file_without_its_section(tmp_path):
    """Without the check, rclpy would apply nothing of it, silently; the node exits 2."""
    path = _write(tmp_path, 'cable_balance_planner:\n  ros__parameters:\n    robot: {mass: 4.0}\n')
    node = _node(path, tmp_path, '-r', '__ns:=/robot1')
    assert (node.returncode, node.stderr) == (
        2, f'cable-balance-planner: error: config {path} must hold '
           "'/robot1/cable_balance_planner: ros__parameters: ...' (or the header '/**:'): the "
           'node runs as /robot1/cable_balance_planner\n')


def test_floats_as_rcl_reads_them():
    text = ('/**:\n  ros__parameters:\n    solver: {tol: 1e-4, bc_tol: 1.0e-9, kkt_tol: 2E-6}\n'
            '    robot: {counterweight_max: .inf, min_tension: -.inf}\n')
    options = config.config_from_yaml_text(text).options
    assert (options.tol, options.bc_tol, options.kkt_tol) == (1e-4, 1e-9, 2e-6)
    robot = config.config_from_yaml_text(text).robot
    assert robot.counterweight_max == math.inf and robot.min_tension == -math.inf


def test_params_to_yaml_reads_back_to_the_same_values():
    params = {'robot.anchors': [-1.0, -1.0, 1.6, 1.1, -0.9, 1.5, 1.0, 1.0, 1.7, -0.9, 1.1, 1.5],
              'robot.mass': 2, 'robot.max_torque': [1, 2, 3, 0.1 + 0.2],
              'robot.counterweight_max': math.inf, 'robot.min_tension': -math.inf,
              'solver.tol': 1.2345678901234567e-5, 'solver.max_nodes': 5000,
              'mode': 'fixed', 'counterweights': [], 'record': False,
              'pulley_trajectory_fields': ('positions', 'velocities')}
    text = config.params_to_yaml(params)
    back = config.params_from_yaml_text(text)
    expected = {k: v for k, v in params.items() if k != 'counterweights'}
    expected.update({'robot.mass': 2.0, 'robot.max_torque': [1.0, 2.0, 3.0, 0.1 + 0.2],
                     'pulley_trajectory_fields': ['positions', 'velocities']})
    assert back == expected
    assert isinstance(back['robot.mass'], float) and isinstance(back['solver.max_nodes'], int)
    again = config.config_from_yaml_text(text)
    assert again.robot.n_cables == 4 and again.robot.max_torque == (1.0, 2.0, 3.0, 0.1 + 0.2)
    assert again.options.tol == 1.2345678901234567e-5


def test_differences_name_the_parameters():
    a = config.config_from_params({})
    b = config.config_from_params({'robot.mass': 2.5, 'solver.tol': 1e-5,
                                   'robot.side_length': 2.2})
    assert config.differences(a, a) == []
    assert config.differences(a, b) == ['robot.anchors', 'robot.mass', 'solver.tol']


@pytest.mark.parametrize('params, message', [
    ({'robot.side_lenght': 2.0},
     'unknown parameter robot.side_lenght (did you mean robot.side_length?)'),
    ({'robot.fo': 1.0}, 'unknown parameter robot.fo'),
    ({'solver.tl': 1e-3, 'frameid': 'map'}, 'unknown parameters solver.tl (did you mean '
     'solver.tol?), frameid (did you mean frame_id?)'),
])
def test_unknown_names_are_suggested(params, message):
    with pytest.raises(ValueError, match=f'^{re.escape(message)}$'):
        config.config_from_params(params)


@pytest.mark.parametrize('value', ['233', '-1', 'seven'])
def test_domain_id_outside_0_232_is_one_line_exit_2(tmp_path, value):
    """The replay, and the node's own check of its command line (`check_command_line`)."""
    from bag_samples import sample_plans, write_recording
    from cable_balance_planner.ros.params import check_command_line

    message = (f'error: ROS_DOMAIN_ID must be an integer from 0 to 232 (the DDS port range), '
               f"got '{value}'\n")
    recorder, _ = write_recording(tmp_path, sample_plans())
    proc = subprocess.run([executable('cable-balance-replay'), recorder.bag_path],
                          capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, ROS_DOMAIN_ID=value))
    assert (proc.returncode, proc.stdout, proc.stderr) == (
        2, '', f'cable-balance-replay: {message}')
    err = io.StringIO()
    saved = os.environ['ROS_DOMAIN_ID']
    try:
        os.environ['ROS_DOMAIN_ID'] = value
        assert check_command_line(['node'], err=err) == 2
    finally:
        os.environ['ROS_DOMAIN_ID'] = saved
    assert err.getvalue() == f'cable_balance_planner: {message}'
