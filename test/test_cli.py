"""
The offline planner as a user runs it: the installed console script in a subprocess.

Also the configuration file (config/robot.yaml) and its error messages.
"""

import json
import os
import subprocess
import sys

from cable_balance_planner.core.planning.config import config_from_params, load_config
import numpy as np
from numpy.testing import assert_allclose
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIG = os.path.join(HERE, '..', 'config', 'robot.yaml')
PLAN = os.path.join(os.path.dirname(sys.executable), 'cable-balance-plan')
PATH1 = ['--start', '0.5', '-0.3', '1.1', '--goal', '-0.1', '0.45', '0.3',
         '--final-time', '1']
JSON_KEYS = {'status', 'mode', 'objective', 'objective_unbalanced', 'counterweights', 'start',
             'goal', 'final_time', 'min_tension', 'tension_feasible', 'active_bounds',
             'solve_time_ms', 'trajectory'}
TRAJECTORY_KEYS = {'t', 'position', 'velocity', 'acceleration', 'torque', 'tension',
                   'pulley_angle', 'cable_length'}


# A first plan of a robot size compiles its libraries (minutes on a loaded machine, on an
# empty cache): the bound is for a hung process, not for the plan.
TIMEOUT = 1800


def run(*args):
    return subprocess.run([PLAN, *args], capture_output=True, text=True, timeout=TIMEOUT)


def test_console_script_is_installed():
    assert os.access(PLAN, os.X_OK), f'{PLAN} missing: pip install the package first'


@pytest.fixture(scope='module')
def path1_json():
    proc = run(*PATH1, '--json', '--samples', '11', '--config', CONFIG)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_json_contract(path1_json):
    out = path1_json
    assert JSON_KEYS <= set(out)
    assert out['status'] == 'success' and out['mode'] == 'balanced'
    assert_allclose(out['counterweights'], [0.9420, 0.0908, 2.0961], atol=1e-3)
    assert abs(out['objective'] / 0.1600 - 1) < 0.01
    assert abs(out['objective_unbalanced'] / 0.6186 - 1) < 0.01
    assert out['start'] == [0.5, -0.3, 1.1] and out['goal'] == [-0.1, 0.45, 0.3]
    assert out['final_time'] == 1.0 and out['tension_feasible'] is True
    assert out['active_bounds'] == [] and out['solve_time_ms'] > 0
    tr = out['trajectory']
    assert set(tr) == TRAJECTORY_KEYS
    assert tr['t'][0] == 0.0 and tr['t'][-1] == 1.0 and len(tr['t']) == 11
    assert_allclose(np.diff(tr['t']), 0.1, rtol=1e-12)
    for key in TRAJECTORY_KEYS - {'t'}:
        assert np.shape(tr[key]) == (11, 3), key
    assert_allclose(tr['position'][0], [0.5, -0.3, 1.1], atol=1e-10)
    assert_allclose(tr['position'][-1], [-0.1, 0.45, 0.3], atol=1e-10)
    assert_allclose(out['min_tension'], np.min(tr['tension']), atol=0.5)
    assert out['min_tension'] <= np.min(tr['tension']) + 1e-9


def test_json_torques_integrate_to_the_objective():
    proc = run(*PATH1, '--json', '--samples', '2001', '--no-compare')
    out = json.loads(proc.stdout)
    tau = np.array(out['trajectory']['torque'])
    J = np.trapezoid(np.sum(tau ** 2, axis=1), out['trajectory']['t'])
    assert abs(J / out['objective'] - 1) < 1e-5
    assert out['objective_unbalanced'] is None


def test_fixed_mode_with_counterweights():
    proc = run(*PATH1, '--json', '--mode', 'fixed', '--counterweights', '0.942', '0.0908',
               '2.0961', '--samples', '3')
    out = json.loads(proc.stdout)
    assert proc.returncode == 0 and out['mode'] == 'fixed'
    assert out['counterweights'] == [0.942, 0.0908, 2.0961]
    assert abs(out['objective'] / 0.1600 - 1) < 0.01


def test_table_output():
    proc = run(*PATH1)
    assert proc.returncode == 0, proc.stderr
    assert 'objective J unbalanced      0.6158' in proc.stdout
    assert 'objective J balanced        0.1591' in proc.stdout
    assert 'reduction                   74.2 %' in proc.stdout
    assert 'mc1 = 0.9420  mc2 = 0.0908  mc3 = 2.0961 kg' in proc.stdout


def test_solver_failure_exits_1_with_a_status(tmp_path):
    config = tmp_path / 'robot.yaml'
    config.write_text('cable_balance_planner:\n  ros__parameters:\n'
                      '    solver: {time_budget: 1.0e-3}\n')
    proc = run(*PATH1, '--json', '--config', str(config))
    assert proc.returncode == 1
    out = json.loads(proc.stdout)
    assert out['status'] == 'time_budget' and out['objective'] is None
    assert 'trajectory' not in out and proc.stderr == ''


BAD_INPUT = [
    (['--start', '0.5', '-0.3', '1.6', '--goal', '0', '0', '1', '--final-time', '1'],
     'start (0.5, -0.3, 1.6) is outside the workspace: z = 1.6 m must be below the lowest '
     'anchor height 1.5 m'),
    (['--start', '0', '0', '1', '--goal', '5', '0', '1', '--final-time', '1'],
     "goal (5, 0, 1) is outside the workspace: (x, y) must lie inside the anchors' "
     'horizontal hull'),
    (['--start', '0', '0', 'nan', '--goal', '0', '0', '1', '--final-time', '1'],
     'start must be finite, got (0, 0, nan)'),
    (PATH1[:-1] + ['0'], 'final_time must be finite and > 0 s, got 0'),
    (PATH1[:-1] + ['-2'], 'final_time must be finite and > 0 s, got -2'),
    (['--start', '0', '0', '--goal', '0', '0', '1', '--final-time', '1'],
     'argument --start: expected 3 arguments'),
    (PATH1 + ['--mode', 'fixed', '--counterweights', '1', '2'],
     'counterweights must be 3 numbers (kg), one per cable, got shape (2,)'),
    (PATH1 + ['--counterweights', '1', '2', '3'],
     "counterweights are given only in mode 'fixed'; mode 'balanced' finds them"),
    (PATH1 + ['--config', '/nonexistent/robot.yaml'],
     'cannot read config /nonexistent/robot.yaml: No such file or directory'),
    (PATH1 + ['--samples', '1'], '--samples must be from 2 to 1000000, got 1'),
    (PATH1[:-2], 'the following arguments are required: --final-time'),
]


@pytest.mark.parametrize('args, message', BAD_INPUT)
def test_bad_input_exits_2_with_one_line(args, message):
    proc = run(*args, '--json')
    assert proc.returncode == 2
    assert proc.stdout == ''
    assert proc.stderr == f'cable-balance-plan: error: {message}\n'


BAD_CONFIGS = [
    ('robot: [1, 2', 'is not valid YAML'),
    ('other_node:\n  ros__parameters: {}', "must hold 'cable_balance_planner: ros__parameters"),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {mass: -3.0}',
     'robot.mass must be from 0.001 to 10000 kg, got -3'),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {pulley_radius: 0.0}',
     'robot.pulley_radius must be from 0.001 to 10 m, got 0'),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {mass: heavy}',
     "robot.mass must be a number, got 'heavy'"),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {masss: 3.0}',
     'unknown parameter robot.masss (did you mean robot.mass?)'),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {anchors: [0.0, 1.0]}',
     'robot.anchors must hold 3 n numbers (x, y, z of each anchor, n >= 3), got 2'),
    ('cable_balance_planner:\n  ros__parameters:\n'
     '    robot: {anchors: [0., 0., 1., 1., 1., 1., 2., 2., 1.]}',
     'robot.anchors must not be collinear seen from above'),
    ('cable_balance_planner:\n  ros__parameters:\n    robot: {counterweight_max: -1.0}',
     'robot.counterweight_max must be from 0 to 100000 kg (or .inf: none), got -1'),
    ('cable_balance_planner:\n  ros__parameters:\n    solver: {max_nodes: 5}',
     'solver.max_nodes must be from 10 to 50000 nodes, got 5'),
]


@pytest.mark.parametrize('text, message', BAD_CONFIGS)
def test_bad_config_exits_2(tmp_path, text, message):
    config = tmp_path / 'robot.yaml'
    config.write_text(text)
    proc = run(*PATH1, '--config', str(config))
    assert proc.returncode == 2 and proc.stdout == ''
    assert proc.stderr.startswith(f'cable-balance-plan: error: config {config}')
    assert message in proc.stderr and proc.stderr.count('\n') == 1
    with pytest.raises(ValueError, match='^config '):
        load_config(str(config))


def test_shipped_config_is_the_paper_robot_and_the_defaults():
    shipped = load_config(CONFIG)
    defaults = config_from_params({})
    assert shipped == defaults


def test_explicit_anchors_make_a_four_cable_robot(tmp_path):
    config = tmp_path / 'robot.yaml'
    config.write_text('cable_balance_planner:\n  ros__parameters:\n    robot:\n'
                      '      anchors: [-1.0, -1.0, 1.6, 1.1, -0.9, 1.5, 1.0, 1.0, 1.7, '
                      '-0.9, 1.1, 1.5]\n      mass: 2.5\n')
    proc = run('--start', '0.3', '-0.2', '0.9', '--goal', '-0.2', '0.3', '0.5',
               '--final-time', '1.2', '--json', '--samples', '5', '--config', str(config))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out['counterweights']) == 4
    assert np.shape(out['trajectory']['torque']) == (5, 4)


def test_core_imports_no_rclpy():
    code = ('import sys, cable_balance_planner, cable_balance_planner.cli\n'
            'from cable_balance_planner import plan\n'
            'plan((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0, compare=False)\n'
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py")]\n'
            'assert not bad, bad\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize('script', ['cable-balance-plan', 'cable-balance-replay'])
def test_help_prints_usage_and_exits_0(script):
    proc = subprocess.run([os.path.join(os.path.dirname(sys.executable), script), '--help'],
                          capture_output=True, text=True, timeout=60)
    assert (proc.returncode, proc.stderr) == (0, '')
    assert proc.stdout.startswith(f'usage: {script} ')
    assert '--config' in proc.stdout


def test_closed_pipe_ends_quietly():
    """``cable-balance-plan ... --json | head -c 10``: no traceback, exit code 141."""
    proc = subprocess.Popen([PLAN, *PATH1, '--json', '--samples', '5001', '--no-compare'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.read(10) == b'{"status":'
    proc.stdout.close()     # the JSON (about 3 MB) does not fit in the pipe
    err = proc.stderr.read()
    assert (proc.wait(timeout=TIMEOUT), err) == (141, b'')


DOC = os.path.join(HERE, '..', 'doc', 'cli.md')
CONFIG_DOC = os.path.join(HERE, '..', 'doc', 'configuration.md')


def _doc_table(first_header, doc=DOC):
    """Return {first cell: second cell} of the table of `doc` whose header starts so."""
    with open(doc) as stream:
        lines = stream.read().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f'| {first_header} |'))
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith('|'):
            break
        cells = [c.strip() for c in line.strip('|').split('|')]
        for key in cells[0].split(', '):
            rows[key.strip('`')] = cells[1].strip('`')
    return rows


def test_doc_lists_every_parameter_with_its_default():
    from cable_balance_planner.core.planning.config import ALL_PARAMETERS

    def shown(value):
        if isinstance(value, bool):
            return 'true' if value else 'false'
        if isinstance(value, list):
            return '[' + ', '.join(map(shown, value)) + ']' if value else 'absent'
        return '.inf' if value == float('inf') else str(value)

    rows = _doc_table('parameter', CONFIG_DOC)
    assert {name: rows.get(name) for name in ALL_PARAMETERS} == {
        name: shown(default) for name, (default, _) in ALL_PARAMETERS.items()}


def test_doc_lists_every_json_key(path1_json):
    rows = _doc_table('key')
    assert set(path1_json) <= set(rows)


def test_pulley_angle_is_zero_at_the_origin_and_grows_as_the_cable_shortens(path1_json):
    """beta_i = (|P_i| - |P_i - X|) / r, the documented zero and sign."""
    from cable_balance_planner.core.model.robot import paper_robot

    robot = paper_robot()
    P, r = np.array(robot.anchors), robot.pulley_radius
    tr = path1_json['trajectory']
    for X, beta, L in zip(tr['position'], tr['pulley_angle'], tr['cable_length']):
        assert_allclose(L, np.linalg.norm(P - X, axis=1), atol=1e-9)
        assert_allclose(beta, (np.linalg.norm(P, axis=1) - L) / r, atol=1e-7)
    # over the motion: beta grows by exactly what the cable shortens, over r
    dL = np.diff(np.array(tr['cable_length'])[[0, -1]], axis=0)[0]
    dbeta = np.diff(np.array(tr['pulley_angle'])[[0, -1]], axis=0)[0]
    assert_allclose(dbeta, -dL / r, atol=1e-7)
