"""
Tests of cable_balance_planner.plots and of ``cable-balance-plan --plot``.

The figures are checked by their line data against ``PlanResult.sample`` and by the PNG
files' signature, header and pixels. Tests that draw skip when matplotlib is missing.
"""

import importlib.util
import json
from pathlib import Path
import struct
import subprocess
import sys

from cable_balance_planner import cli, plan, plots, RobotParameters
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
PATH_1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0)
PATH_2 = ((-0.4, -0.2, 0.55), (0.35, 0.05, 1.2), 1.0)
CLI_PATH_1 = ['--start', '0.5', '-0.3', '1.1', '--goal', '-0.1', '0.45', '0.3',
              '--final-time', '1']
SAMPLES = 41
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
INSTALL_HINT = "pip install 'cable_balance_planner[plot]'"


@pytest.fixture(scope='module')
def mpl():
    """Skip the test without matplotlib; return it."""
    return pytest.importorskip('matplotlib')


@pytest.fixture(scope='module')
def plans():
    """Return the unbalanced and the balanced plan of the paper's Path 1."""
    unbalanced = plan(*PATH_1, mode='fixed', compare=False)
    balanced = plan(*PATH_1, mode='balanced', compare=False)
    assert unbalanced.success and balanced.success
    return unbalanced, balanced


def lines_by_gid(ax):
    """Return {gid: Line2D} of an axes."""
    return {line.get_gid(): line for line in ax.get_lines() if line.get_gid()}


def png_size(path):
    """Check the PNG signature, IHDR and IEND chunks; return (width, height)."""
    data = Path(path).read_bytes()
    assert data[:8] == PNG_SIGNATURE
    length, kind = struct.unpack('>I4s', data[8:16])
    assert (length, kind) == (13, b'IHDR')
    assert data[-8:-4] == b'IEND'
    return struct.unpack('>II', data[16:24])


def test_write_figures_writes_valid_pngs(mpl, plans, tmp_path):
    from matplotlib.image import imread
    out_dir = tmp_path / 'new' / 'figures'
    paths = plots.write_figures(*plans, out_dir, samples=SAMPLES)
    assert paths == [str(out_dir / f'{name}.png') for name in plots.FIGURES]
    for path in paths:
        width, height = png_size(path)
        assert 600 <= width <= 2000 and 300 <= height <= 1200, (path, width, height)
        assert 10e3 < Path(path).stat().st_size < 400e3
        pixels = imread(path)
        assert pixels.shape[:2] == (height, width)
        drawn = np.any(pixels[..., :3] < 0.9, axis=-1)
        assert 0.01 < drawn.mean() < 0.6, path


@pytest.mark.parametrize('make, field', [(plots.plot_position, 'X'),
                                         (plots.plot_velocity, 'X_dot'),
                                         (plots.plot_torques, 'tau'),
                                         (plots.plot_tensions, 'T'),
                                         (plots.plot_cable_speeds, 'L_dot')])
def test_lines_are_the_plan_data(mpl, plans, make, field):
    fig = make(*plans, samples=SAMPLES)
    axes = fig.axes
    assert len(axes) == 3
    for result in plans:
        name = plots.plan_name(result)
        reference = result.sample(SAMPLES)
        for k, ax in enumerate(axes):
            line = lines_by_gid(ax)[name]
            np.testing.assert_allclose(line.get_xdata(), reference.t, rtol=0, atol=1e-12)
            np.testing.assert_allclose(line.get_ydata(), getattr(reference, field)[k],
                                       rtol=1e-12, atol=1e-12)
            assert line.get_label() == f'{name}, J = {result.objective:.4f} (N m)$^2$ s'
            assert ax.get_xlabel() == 'time t (s)'
            assert '(' in ax.get_ylabel() and ax.get_ylabel().endswith(')')
    legend = axes[0].get_legend()
    assert [t.get_text().split(',')[0] for t in legend.get_texts()][:2] == [
        'unbalanced', 'balanced']
    suptitle = fig._suptitle.get_text()  # Figure.get_suptitle: matplotlib >= 3.8
    assert suptitle.endswith(', (0.5, -0.3, 1.1) \u2192 (-0.1, 0.45, 0.3) m in 1 s')


def test_tension_figure_marks_minimum_and_bound(mpl, plans):
    fig = plots.plot_tensions(*plans, samples=SAMPLES)
    for i, ax in enumerate(fig.axes):
        lines = lines_by_gid(ax)
        bound = lines['min_tension']
        assert np.all(np.asarray(bound.get_ydata()) == plans[0].robot.min_tension)
        for result in plans:
            marker = lines[f'{plots.plan_name(result)}:min']
            assert marker.get_xdata()[0] == result.min_tension_time[i]
            assert marker.get_ydata()[0] == result.min_tension[i]
    # Unconstrained, the unbalanced Path 1 dips below zero tension in cable 2; within the
    # default limits it keeps T >= 0 N, and the axes show the band below the bound.
    assert plans[0].min_tension[1] >= -1e-6 and plans[0].constrained
    assert fig.axes[1].get_ylim()[0] < 0.0


def test_speed_figure_draws_the_speed_limit_and_its_arc(mpl):
    # the unconstrained unbalanced Path 1 runs cable 2 at 1.91 m/s
    robot = RobotParameters(max_speed=1.6)
    result = plan(*PATH_1, mode='fixed', robot=robot, compare=False)
    assert result.success and result.max_abs_cable_speed[1] <= 1.6 + 1e-6
    arcs = [a for a in result.active_limits if a['limit'] == 'max_speed']
    assert [a['cable'] for a in arcs] == [2]
    fig = plots.plot_cable_speeds(result, samples=SAMPLES)
    for ax in fig.axes:
        assert {line.get_ydata()[0] for line in ax.get_lines()
                if line.get_gid() == 'max_speed'} == {1.6, -1.6}
    spans = [p for p in fig.axes[1].patches if p.get_gid() == 'unbalanced:active:max_speed']
    assert spans and not fig.axes[0].patches


def test_figures_draw_the_limits_and_shade_the_active_arcs(mpl):
    robot = RobotParameters(min_tension=5.0, max_tension=40.0, max_torque=0.95)
    result = plan(*PATH_1, mode='fixed', robot=robot, compare=False)
    assert result.success and result.active_limits
    tensions = plots.plot_tensions(result, samples=SAMPLES)
    torques = plots.plot_torques(result, samples=SAMPLES)
    for i in range(3):
        lines = lines_by_gid(tensions.axes[i])
        assert lines['min_tension'].get_ydata()[0] == 5.0
        assert lines['max_tension'].get_ydata()[0] == 40.0
        assert {line.get_ydata()[0] for line in torques.axes[i].get_lines()
                if line.get_gid() == 'max_torque'} == {0.95, -0.95}
    for arc in result.active_limits:
        fig = tensions if arc['limit'] in ('min_tension', 'max_tension') else torques
        ax = fig.axes[arc['cable'] - 1]
        spans = [p for p in ax.patches
                 if p.get_gid() == f"{plots.plan_name(result)}:active:{arc['limit']}"]
        assert spans, arc
        x0 = min(p.get_x() if hasattr(p, 'get_x') else p.get_xy()[0][0] for p in spans)
        assert x0 == pytest.approx(arc['t_start'])


def test_robot_view_shows_anchors_cables_path_and_counterweights(mpl, plans):
    unbalanced, balanced = plans
    fig = plots.plot_robot(*plans, samples=SAMPLES)
    (ax,) = fig.axes
    lines = lines_by_gid(ax)
    P = balanced.robot.P
    np.testing.assert_array_equal(np.array(lines['anchors'].get_data_3d()).T, P)
    for result in plans:
        path = np.array(lines[plots.plan_name(result)].get_data_3d())
        np.testing.assert_allclose(path, result.sample(SAMPLES).X, rtol=1e-12, atol=1e-12)
    for when, X in (('start', balanced.start), ('goal', balanced.goal)):
        for i in range(balanced.robot.n_cables):
            cable = np.array(lines[f'cable:{when}:{i}'].get_data_3d()).T
            np.testing.assert_allclose(cable, [P[i], X], atol=1e-12)
    texts = [t.get_text() for t in ax.texts]
    for i, mc in enumerate(balanced.counterweights):
        assert f'$mc_{{{i + 1}}}$ = {mc:.3f} kg' in texts
        assert f'counterweight:start:{i}' in lines
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert 'cables at start' in labels and 'counterweights at start' in labels
    assert [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()] == ['x (m)', 'y (m)', 'z (m)']


def test_plots_reject_failed_and_mixed_plans(plans):
    from dataclasses import replace
    failed = replace(plans[1], success=False, status='diverged', message='no luck')
    with pytest.raises(ValueError, match=r'failed plan \(diverged\): no luck'):
        plots.plot_torques(plans[0], failed)
    other = plan(*PATH_2, mode='fixed', compare=False)
    with pytest.raises(ValueError, match='same task'):
        plots.plot_position(plans[0], other)
    with pytest.raises(ValueError, match='at least one'):
        plots.plot_robot()


def test_cli_plot_writes_figures_and_keeps_json(mpl, tmp_path, capsys):
    out_dir = tmp_path / 'figs'
    rc = cli.main(CLI_PATH_1 + ['--samples', '5', '--json', '--plot', str(out_dir)])
    out, err = capsys.readouterr()
    assert rc == 0
    data = json.loads(out)
    assert data['status'] == 'success' and len(data['trajectory']['t']) == 5
    assert err == f'cable-balance-plan: wrote {len(plots.FIGURES)} figures to {out_dir}\n'
    for name in plots.FIGURES:
        png_size(out_dir / f'{name}.png')


@pytest.mark.parametrize('mode_args, given', [([], 'balanced'),
                                              (['--mode', 'fixed'], 'unbalanced'),
                                              (['--mode', 'fixed', '--counterweights', '1',
                                                '1', '1'], 'fixed')])
def test_cli_plot_compares_unbalanced_with_balanced(monkeypatch, tmp_path, capsys, mode_args,
                                                    given):
    drawn = []
    monkeypatch.setattr(cli, 'require_matplotlib', lambda: None)
    monkeypatch.setattr(cli, 'write_figures',
                        lambda u, b, out_dir: drawn.append((u, b, out_dir)) or ['a', 'b'])
    rc = cli.main(CLI_PATH_1 + mode_args + ['--json', '--plot', str(tmp_path)])
    printed = json.loads(capsys.readouterr().out)
    assert rc == 0
    ((unbalanced, balanced, out_dir),) = drawn
    assert out_dir == str(tmp_path)
    assert (unbalanced.mode, balanced.mode) == ('fixed', 'balanced')
    assert not np.any(unbalanced.counterweights)
    assert np.array_equal(unbalanced.start, printed['start'])
    assert balanced.final_time == printed['final_time'] == 1.0
    if given != 'fixed':
        shown = {'unbalanced': unbalanced, 'balanced': balanced}[given]
        assert shown.objective == printed['objective']


def test_cli_plot_without_matplotlib_says_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, 'matplotlib', None)
    rc = cli.main(CLI_PATH_1 + ['--json', '--plot', str(tmp_path / 'figs')])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ''
    assert err.count('\n') == 1 and INSTALL_HINT in err
    assert not (tmp_path / 'figs').exists()
    with pytest.raises(ImportError, match=r"pip install 'cable_balance_planner\[plot\]'"):
        plots.require_matplotlib()


def test_cli_plot_into_a_file_is_a_user_error(mpl, tmp_path, capsys):
    target = tmp_path / 'taken'
    target.write_text('')
    rc = cli.main(CLI_PATH_1 + ['--plot', str(target)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ''
    assert err.startswith(f'cable-balance-plan: error: --plot {target}: ')
    assert err.count('\n') == 1


def test_plots_and_cli_import_without_matplotlib():
    code = ('import sys; import cable_balance_planner.cli, cable_balance_planner.plots; '
            "assert 'matplotlib' not in sys.modules")
    subprocess.run([sys.executable, '-c', code], cwd=REPO, check=True, timeout=60)


def test_paper_comparison_script_prints_the_table(capsys):
    spec = importlib.util.spec_from_file_location(
        'paper_comparison', REPO / 'scripts' / 'paper_comparison.py')
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main(['--no-figures']) == 0
    rows = [line.split('|')[1:-1] for line in capsys.readouterr().out.splitlines()[2:]]
    assert len(rows) == 2 * (2 + 1 + 3)
    expected = []
    for number, path in script.PATHS.items():
        paper = [path['J_unbalanced'], path['J_balanced'], None, *path['mc']]
        expected += [(number, value) for value in paper]
    for row, (number, paper) in zip(rows, expected):
        assert int(row[0]) == number
        if paper is not None:
            assert float(row[3]) == paper
            # This planner reproduces the paper's tables to within 1 %.
            assert abs(float(row[4]) - paper) <= 0.01 * paper


def test_tension_legend_names_the_grey_bands_and_the_active_limit_band(mpl):
    robot = RobotParameters(min_tension=5.0, max_tension=40.0, max_torque=0.95)
    result = plan(*PATH_1, mode='fixed', robot=robot, compare=False)
    assert result.success and result.active_limits
    kinds = {a['limit'] for a in result.active_limits}
    for fig, limits in ((plots.plot_tensions(result, samples=SAMPLES),
                         {'min_tension', 'max_tension'}),
                        (plots.plot_torques(result, samples=SAMPLES), {'max_torque'})):
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert len(labels) == len(set(labels))
        if 'min_tension' in limits:
            assert plots.OUT_OF_LIMITS in labels
        if kinds & limits:
            assert f'limit active, {plots.plan_name(result)}' in labels
        # every labelled band of any cable is in the legend
        for ax in fig.axes:
            for patch in ax.patches:
                if not patch.get_label().startswith('_'):
                    assert patch.get_label() in labels


def test_robot_view_shadows_lie_on_the_floor_and_counterweights_above_it(mpl, plans):
    fig = plots.plot_robot(*plans, samples=SAMPLES)
    (ax,) = fig.axes
    lines = lines_by_gid(ax)
    for gid in ('frame:floor', *(f'{plots.plan_name(r)}:floor' for r in plans)):
        z = np.asarray(lines[gid].get_data_3d()[2])
        assert np.all(z == 0.0), gid
    P = plans[1].robot.P
    for i in range(P.shape[0]):
        for when in ('start', 'goal'):
            z = lines[f'counterweight:{when}:{i}'].get_data_3d()[2][0]
            assert 0.0 < z < P[i, 2], (when, i, z)
    assert ax.get_zlim()[0] <= 0.0


def test_design_legend_does_not_cover_the_bars(mpl):
    from types import SimpleNamespace

    from cable_balance_planner.design_cli import CASES, plot_tasks

    rng = np.random.default_rng(4)
    tasks = [SimpleNamespace(spec=SimpleNamespace(name=f'task {k}'),
                             **{key: float(rng.uniform(0.1, 1.0)) for key, _, _ in CASES})
             for k in range(8)]
    fig = plot_tasks(SimpleNamespace(tasks=tasks, counterweights=[0.9, 0.1, 2.0]))
    fig.canvas.draw()
    (ax,) = fig.axes
    legend = ax.get_legend().get_window_extent()
    bars = [p.get_window_extent() for p in ax.patches]
    assert bars and not [b for b in bars if legend.overlaps(b)]
    assert not legend.overlaps(ax.get_window_extent())
