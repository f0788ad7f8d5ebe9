"""
Counterweight design for a workload: `cable-balance-design` as a user runs it.

The recommended masses of a seeded 20-move workload are checked against an independent
direct-method design of the same moves (`direct_task_reference.solve_direct_task`: one
NLP over all motions and the common masses); the table, the JSON and the figures are
read back; bad input is one line on stderr with exit code 2.
"""

import json
import os
import subprocess
import sys

from cable_balance_planner.core.model.robot import paper_robot, RobotParameters
from cable_balance_planner.core.planning.design import design_counterweights
from cable_balance_planner.core.planning.workload import (draw_moves, parse_workload,
                                                          RandomMoves, TaskSpec)
from direct_task_reference import solve_direct_task
import numpy as np
from numpy.testing import assert_allclose
from planner_client import check_installed_copy
import pytest
import yaml

DESIGN = os.path.join(os.path.dirname(sys.executable), 'cable-balance-design')
WORKLOAD_20 = {'region': 'hull', 'margin': 0.15, 'moves': 20, 'final_time': [0.8, 1.5],
               'seed': 7}
CYCLE = {'name': 'pick and place', 'waypoints': [[0.5, -0.3, 1.1], [-0.1, 0.45, 0.3],
                                                 [0.35, 0.05, 1.2]],
         'times': [1.0, 1.0, 1.0], 'cycle': True}
TASK_KEYS = {'name', 'cycle', 'waypoints', 'times', 'objective', 'objective_unbalanced',
             'objective_per_move_optimal', 'reduction_percent', 'min_tension', 'feasible',
             'moves'}


def run(*args, timeout=300, command=DESIGN):
    check_installed_copy()
    return subprocess.run([command, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def write(tmp_path, document, name='workload.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document))
    return path


def generous_budget(tmp_path):
    """Return a config file with a time budget per solve that a loaded machine keeps."""
    return write(tmp_path, {'cable_balance_planner': {'ros__parameters': {
        'solver': {'time_budget': 20.0}}}}, 'robot.yaml')


def direct(moves):
    robot = paper_robot()
    out = solve_direct_task(robot.P, robot.mass, robot.pulley_radius, robot.pulley_inertia,
                            robot.damping, robot.gravity,
                            [(m.start, m.goal, m.final_time) for m in moves])
    assert out['success'], out['message']
    return out


@pytest.mark.slow
def test_design_of_20_random_moves_equals_the_direct_method(tmp_path):
    path = write(tmp_path, {'workload': WORKLOAD_20})
    proc = run(path, '--json', '--workers', 2, '--config', generous_budget(tmp_path))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['status'] == 'success' and out['moves'] == 20 and len(out['tasks']) == 20
    assert out['workers'] == 2
    # progress on stderr, one line per round, ending with the total number of solves
    progress = [line for line in proc.stderr.splitlines() if 'solves' in line]
    assert progress and f"({out['solves']} in total" in progress[-1]
    reference = direct(draw_moves(paper_robot(), RandomMoves(**{
        **WORKLOAD_20, 'final_time': tuple(WORKLOAD_20['final_time'])})))
    assert_allclose(out['counterweights'], reference['counterweights'], atol=1e-3)
    assert abs(out['objective'] / reference['objective'] - 1.0) < 1e-4
    # the per-task rows add up to the totals and respect the bounds
    tasks = out['tasks']
    assert sum(t['objective'] for t in tasks) == pytest.approx(out['objective'], rel=1e-12)
    assert sum(t['objective_unbalanced'] for t in tasks) == pytest.approx(
        out['objective_unbalanced'], rel=1e-12)
    for t in tasks:
        assert TASK_KEYS <= set(t)
        assert t['objective_per_move_optimal'] <= t['objective'] * (1 + 1e-9)
        assert t['moves'][0]['counterweights'] == out['counterweights']
    assert_allclose([t['objective'] for t in tasks], reference['objectives'], rtol=1e-3)
    assert out['objective_per_move_optimal'] < out['objective'] < out['objective_unbalanced']


@pytest.fixture(scope='module')
def small_design(tmp_path_factory):
    """Design the pick-and-place cycle and two random moves, with --json and --plot."""
    tmp = tmp_path_factory.mktemp('design')
    path = write(tmp, {'tasks': [CYCLE], 'workload': {
        'region': 'box', 'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 0.3, 1.0]},
        'moves': 2, 'final_time': [0.8, 1.2], 'seed': 3}})
    figures = tmp / 'figures'
    proc = run(path, '--json', '--plot', figures, '--workers', 1, '--config',
               generous_budget(tmp))
    assert proc.returncode == 0, proc.stderr
    return path, json.loads(proc.stdout), figures


def test_design_json_and_figures(small_design):
    path, out, figures = small_design
    assert [t['name'] for t in out['tasks']] == ['pick and place', 'random 1', 'random 2']
    cycle = out['tasks'][0]
    assert cycle['cycle'] is True and len(cycle['moves']) == 3
    assert cycle['waypoints'] == CYCLE['waypoints']
    for task in out['tasks'][1:]:
        for X in task['waypoints']:
            assert np.all(np.array(X) >= [-0.3, -0.3, 0.4]) and np.all(
                np.array(X) <= [0.3, 0.3, 1.0])
    assert out['feasible'] is True
    # the scan along each axis has its minimum at the recommended masses
    scan = np.array(out['scan']['objective'])
    offsets = np.array(out['scan']['offsets'])
    assert scan.shape == (3, offsets.size)
    assert np.all(np.nanargmin(scan, axis=1) == np.flatnonzero(offsets == 0.0)[0])
    assert scan[0, offsets == 0.0][0] == out['objective']
    import matplotlib.image
    for name in ('design_tasks', 'design_mass_scan'):
        image = matplotlib.image.imread(figures / f'{name}.png')
        assert image.shape[0] > 200 and image.shape[1] > 400
        assert np.std(image[..., :3]) > 0.05       # not blank


def test_design_table_matches_the_json(small_design):
    path, out, _ = small_design
    proc = run(path, '--workers', 1, '--quiet', '--config', generous_budget(path.parent))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ''
    lines = proc.stdout.splitlines()
    masses = '  '.join(f'mc{i + 1} = {m:.4f}' for i, m in enumerate(out['counterweights']))
    assert masses in lines[1]
    for task in out['tasks'] + [dict(out, name='total')]:
        row = next(line for line in lines if line.strip().startswith(task['name'] + ' '))
        assert f"{task['objective_unbalanced']:.4f}" in row
        assert f"{task['objective']:.4f}" in row
        assert f"{task['objective_per_move_optimal']:.4f}" in row
        assert f"{task['reduction_percent']:.1f}" in row
        assert row.split()[-1] == 'yes'


def test_design_in_python_with_a_given_executor():
    """design_counterweights accepts any Executor; a one-task design is that task's plan."""
    from concurrent.futures import ThreadPoolExecutor

    from cable_balance_planner import plan_task
    spec = TaskSpec(CYCLE['name'], tuple(map(tuple, CYCLE['waypoints'])),
                    tuple(CYCLE['times']), True)
    with ThreadPoolExecutor(2) as pool:
        design = design_counterweights([spec], executor=pool, time_budget=20.0)
    task = plan_task(CYCLE['waypoints'], CYCLE['times'], cycle=True, time_budget=20.0)
    assert design.success and task.success
    assert_allclose(design.counterweights, task.counterweights, atol=1e-12)
    assert design.objective == pytest.approx(task.objective, rel=1e-12)
    assert design.workers is None
    report = design.tasks[0]
    assert report.objective_unbalanced == pytest.approx(task.objective_unbalanced, rel=1e-12)
    assert report.reduction_percent == pytest.approx(
        100 * (1 - task.objective / task.objective_unbalanced))


def test_random_moves_are_seeded_and_inside_the_region():
    robot = paper_robot()
    spec = RandomMoves(moves=50, final_time=(0.5, 2.0), seed=4, margin=0.2)
    moves = draw_moves(robot, spec)
    assert moves == draw_moves(robot, spec)
    assert moves != draw_moves(robot, RandomMoves(**{**spec.__dict__, 'seed': 5}))
    tf = [m.final_time for m in moves]
    assert min(tf) >= 0.5 and max(tf) <= 2.0
    points = np.array([m.start for m in moves] + [m.goal for m in moves])
    assert np.min(points[:, 2]) >= 0.2 and np.max(points[:, 2]) <= 1.3
    # at least the margin from each side of the anchors' triangle
    P = robot.P[:, :2]
    for a, b in zip(P, np.roll(P, -1, axis=0)):
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        distance = (points[:, :2] - a) @ normal
        distance *= np.sign(np.mean(distance))
        assert np.min(distance) >= 0.2


@pytest.mark.parametrize('document, match', [
    ({'tasks': [dict(CYCLE, waypoints=[[0.5, -0.3, 1.1], [3.0, 0.0, 1.0]], cycle=False,
                     times=[1.0])]},
     r"^task 'pick and place': waypoints\[1\] \(3, 0, 1\) is outside the workspace"),
    ({'tasks': [dict(CYCLE, times=[1.0, 0.0, 1.0])]},
     r"^task 'pick and place': times\[1\] must be finite and > 0 s, got 0$"),
    ({'tasks': [dict(CYCLE, times=[1.0, -1.0, 1.0])]}, r"^task 'pick and place': times\[1\]"),
    ({'tasks': [dict(CYCLE, times=[1.0, 1.0])]},
     r"^task 'pick and place': times must hold one motion time per move: 3"),
    ({'tasks': [{'name': 'x', 'times': [1.0]}]}, r"^task 'x': waypoints: missing"),
    ({'tasks': [dict(CYCLE, speed=2)]}, r"^task 'pick and place': unknown field\(s\) speed"),
    ({'tasks': [CYCLE, CYCLE]}, r"^task 'pick and place': name: two tasks"),
    ({'workload': {'region': 'box', 'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 2.0, 1.0]},
                   'moves': 3, 'final_time': [1, 2]}},
     r'^workload: box: corner \d of the box \(.*\) is outside the workspace'),
    ({'workload': {'region': 'box', 'box': {'min': [-0.3, -0.3, 0.4], 'max': [0.3, 0.3, 1.6]},
                   'moves': 3, 'final_time': [1, 2]}},
     r'^workload: box: corner \d .* below the lowest anchor height'),
    ({'workload': {'margin': 0.8, 'moves': 3, 'final_time': [1, 2]}},
     r'^workload: margin 0.8 m leaves no height range'),
    ({'workload': {'margin': 0.6, 'z': [0.5, 1.0], 'moves': 3, 'final_time': [1, 2]}},
     r"^workload: margin 0.6 m leaves nothing of the anchors' hull"),
    ({'workload': {'z': [0.5, 1.7], 'moves': 3, 'final_time': [1, 2]}},
     r'^workload: z: the upper end of the height range .* outside the workspace'),
    ({'workload': {'moves': 3, 'final_time': [0.0, 2]}},
     r'^workload: final_time must be \[min, max\] with 0 < min <= max'),
    ({'workload': {'moves': 0, 'final_time': [1, 2]}}, r'^workload: moves must be an integer'),
    ({'workload': {'moves': 3}}, r'^workload: final_time: missing'),
    ({'workload': {'moves': 3, 'final_time': [1, 2], 'region': 'sphere'}},
     r"^workload: region must be 'hull' or 'box'"),
    ({'robot': {}}, r'must hold tasks'),
])
def test_bad_workloads(document, match):
    tasks, random_moves = None, None
    with pytest.raises(ValueError, match=match):
        tasks, random_moves = parse_workload(document)
        design_counterweights(tasks, random_moves, workers=1)


@pytest.mark.parametrize('document, needle', [
    (None, 'cannot read workload'),
    ({'tasks': [dict(CYCLE, waypoints=[[0.5, -0.3, 1.1], [0.0, 0.0, 1.8]], cycle=False,
                     times=[1.0])]}, "task 'pick and place': waypoints[1]"),
    ({'tasks': [dict(CYCLE, times=[1.0, 0.0, 1.0])]}, "task 'pick and place': times[1]"),
    ({'workload': {'region': 'box', 'box': {'min': [-0.3, -0.3, -0.5], 'max': [0.3, 0.3, 1]},
                   'moves': 3, 'final_time': [1, 2]}}, 'workload: box: corner'),
    ('tasks: [unclosed', 'is not valid YAML'),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, document, needle):
    if document is None:
        path = tmp_path / 'missing.yaml'
    elif isinstance(document, str):
        path = tmp_path / 'broken.yaml'
        path.write_text(document)
    else:
        path = write(tmp_path, document)
    proc = run(path, '--json')
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('cable-balance-design: error: '), lines
    assert needle in lines[0]
    assert 'Traceback' not in proc.stderr


def test_bad_workers_and_robot(tmp_path):
    path = write(tmp_path, {'tasks': [CYCLE]})
    proc = run(path, '--workers', 0)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1
    assert '--workers must be from 1 to ' in proc.stderr
    # a robot whose workspace does not hold the task
    small = RobotParameters(anchors=((-0.5, -0.3, 1.5), (0.5, -0.3, 1.5), (0.0, 0.6, 1.5)))
    spec = TaskSpec('pick and place', tuple(map(tuple, CYCLE['waypoints'])),
                    tuple(CYCLE['times']), True)
    with pytest.raises(ValueError, match=r"^task 'pick and place': waypoints\[0\]"):
        design_counterweights([spec], robot=small, workers=1)


def test_ros2_run_executable(tmp_path):
    """``ros2 run cable_balance_planner design`` runs <prefix>/lib/cable_balance_planner/design."""
    from ament_index_python.packages import get_package_prefix
    command = os.path.join(get_package_prefix('cable_balance_planner'), 'lib',
                           'cable_balance_planner', 'design')
    path = write(tmp_path, {'tasks': [{'name': 'one move', 'waypoints': CYCLE['waypoints'][:2],
                                       'times': [1.0]}]})
    proc = run(path, '--json', '--workers', 1, command=command)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert_allclose(out['counterweights'], [0.9420, 0.0908, 2.0961], atol=1e-3)   # Path 1
