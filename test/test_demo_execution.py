"""
The main job executes its plan: scripts/demo_path1.py with the simulator node, over DDS.

The script runs as a user runs it (its own process, the installed planner and simulator
nodes; the loopback environment and domain come from conftest.py). What the user relies on:
it exits 0, its printed execution table shows Path 1 tracked within 1 mm and the measured
tensions within 1 % or 0.1 N of the planned ones (what test_sim_execution.py shows for the
Python simulation), the figure is a PNG that matplotlib reads, and the planner's recording
is still kept. The measures themselves are checked against synthetic runs with known errors.
"""

import os
import re
import subprocess
import sys

import numpy as np
from planner_client import check_installed_copy, ROOT
import pytest

sys.path.insert(0, os.path.join(ROOT, 'scripts'))
import demo_execution  # noqa: E402, I100 (scripts/ on the path first)

SCRIPT = os.path.join(ROOT, 'scripts', 'demo_path1.py')
NUMBER = r'(-?\d+\.\d+)'


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    check_installed_copy()
    record_dir = tmp_path_factory.mktemp('demo')
    run = subprocess.run([sys.executable, SCRIPT, '--record-dir', str(record_dir)],
                         capture_output=True, text=True, timeout=300, cwd=str(record_dir))
    return run, record_dir


def row(output, label):
    """Return the numbers of the printed table row starting with `label`."""
    match = re.search(rf'^{re.escape(label)}\s+{NUMBER}(?:\s+{NUMBER})?', output, re.M)
    assert match, f'no row {label!r} in:\n{output}'
    return [float(v) for v in match.groups() if v is not None]


def test_path1_is_executed_within_a_millimetre_and_the_planned_tensions(demo):
    run, _ = demo
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    # today's table is still there, the execution table beside it
    assert row(out, 'J balanced (N m)^2 s')[0] == pytest.approx(0.16, rel=0.02)
    tracking, bound = row(out, 'tracking max mm')
    assert 0.0 < tracking < 1.0 and bound == 1.0
    assert 0.0 <= row(out, 'tracking at tf mm')[0] <= tracking
    for cable in (1, 2, 3):
        dT = row(out, f'T{cable} max |dT| N')[0]
        relative = row(out, f'T{cable} max rel. error %')[0]
        # within 1 % of the planned tension, or 0.1 N (the relative error's floor)
        assert 0.0 < dT and (relative <= 1.0 or dT <= 0.1), (cable, dT, relative)
    samples = re.search(r'tensions within 1 % or 0.1 N over \[0, tf\]: yes \((\d+) poses, '
                        r'(\d+) tension samples\)', out)
    assert samples, out
    # the simulator publishes at 200 Hz; a late tick on a loaded machine advances at most
    # 50 ms (sim_node.MAX_TICK): at least 20 samples over [0, 1 s]
    assert min(int(v) for v in samples.groups()) >= 15
    assert 'simulator exit code 0' in out


def test_the_figure_is_a_png_in_the_record_dir_and_the_recording_is_kept(demo):
    run, record_dir = demo
    figure = os.path.join(record_dir, demo_execution.FIGURE)
    assert f'figure: {figure}' in run.stdout
    with open(figure, 'rb') as stream:
        assert stream.read(8) == b'\x89PNG\r\n\x1a\n'
    import matplotlib.image
    image = matplotlib.image.imread(figure)
    assert image.shape[0] > 300 and image.shape[1] > 500
    bag = re.search(r'^recording: (\S+) \(node exit code 0\)', run.stdout, re.M)
    assert bag and os.path.exists(bag.group(1)), run.stdout


def synthetic_plan():
    """Return a rest-to-rest plan as the script reads it (100 Hz), and its exact X, T."""
    start, goal = np.array([0.5, -0.3, 1.1]), np.array([-0.1, 0.45, 0.3])

    def X(t):
        s = np.clip(t, 0.0, 1.0)
        return start[:, None] + (goal - start)[:, None] * (10 * s**3 - 15 * s**4 + 6 * s**5)

    def T(t):
        return np.array([12.0 + np.sin(3 * t), 3.0 + 20 * t, 17.0 - 2 * t**2])

    t = np.linspace(0.0, 1.0, 101)
    X_dot = (goal - start)[:, None] * (30 * t**2 - 60 * t**3 + 30 * t**4)
    return {'t': t, 'X': X(t), 'X_dot': X_dot, 'T': T(t)}, X, T


def test_the_measures_report_known_errors():
    plan, X, T = synthetic_plan()
    t = np.round(np.arange(-4, 300) * 0.005, 12)  # -0.02 .. 1.495 s, 200 Hz
    offset = np.where(t <= 1.0, 0.4e-3 * np.sin(np.pi * np.clip(t, 0, 1)), 0.5e-3)
    executed = X(t) + np.array([0.0, 0.0, 1.0])[:, None] * offset
    tensions = T(t) + np.array([0.05, 0.05, -0.3])[:, None]
    result = demo_execution.compare(plan, {'t': t, 'X': executed, 't_T': t, 'T': tensions})
    assert result['max_position_error'] == pytest.approx(0.4e-3, rel=1e-3)
    assert result['end_position_error'] == pytest.approx(0.0, abs=1e-8)
    assert result['held_position_error'] == pytest.approx(0.5e-3, rel=1e-6)
    np.testing.assert_allclose(result['max_tension_error'], [0.05, 0.05, 0.3], rtol=1e-6)
    # relative to the planned tension, or to 10 N below it (1 % of 10 N = the 0.1 N floor)
    np.testing.assert_allclose(result['max_relative_tension_error'],
                               [0.05 / 12.0, 0.005, 0.3 / 15.0], rtol=1e-3)
    assert not result['tensions_agree']
    within = demo_execution.compare(plan, {'t': t, 'X': X(t), 't_T': t, 'T': T(t) + 0.09})
    # the plan between its 100 Hz points: cubic Hermite, 1e-8 m off this quintic
    assert within['tensions_agree'] and within['max_position_error'] < 1e-7
