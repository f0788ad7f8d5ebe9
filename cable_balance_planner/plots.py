"""
Figures of plans, after the paper's Figures 4-15 (optional extra ``plot``: matplotlib).

Every ``plot_*`` function takes one or more successful PlanResults of the same task (usually
the unbalanced and the balanced plan) and returns a matplotlib Figure drawn on the Agg
canvas. Figures are built without pyplot, so nothing here changes the user's backend or keeps
figures alive after the caller drops them. matplotlib is imported only inside the functions
that plot: this module imports without it, and `require_matplotlib` says how to install it.

Each line of a plan's data carries the gid ``'<name>'`` (the plan's name: 'unbalanced',
'balanced' or 'fixed'), so the lines of a figure can be found again, e.g. by tests.
"""

import math
import os

import numpy as np

from .core.report import fixed

INSTALL_HINT = "pip install 'cable_balance_planner[plot]'"
# Uniform samples of each plotted curve.
SAMPLES = 201
# Resolution of written PNGs; the figure sizes below are in inches.
DPI = 100
# Line style of each kind of plan.
STYLES = {
    'unbalanced': {'color': 'tab:red', 'linestyle': '--'},
    'balanced': {'color': 'tab:blue', 'linestyle': '-'},
    'fixed': {'color': 'tab:green', 'linestyle': '-.'},
}
COMPONENTS = ('x', 'y', 'z')
# Camera of the 3-D view, degrees.
VIEW_ELEVATION, VIEW_AZIMUTH = 18.0, -138.0
# Legend entry of the grey bands beyond the tension limits.
OUT_OF_LIMITS = 'beyond the tension limits'
# Height of the floor (the ground plane of the paper's frame), m: shadows lie on it.
FLOOR_Z = 0.0
# Figure names of `write_figures`, in writing order.
FIGURES = ('position', 'velocity', 'torque', 'tension', 'cable_speed', 'robot_3d')


def require_matplotlib():
    """
    Import matplotlib.

    Returns
    -------
    module
        The matplotlib package.

    Raises
    ------
    ImportError
        If matplotlib is not installed, with a message saying how to install it.

    """
    try:
        import matplotlib
    except ImportError:
        raise ImportError(f'plotting needs matplotlib: {INSTALL_HINT}') from None
    return matplotlib


def plan_name(result):
    """Return 'balanced', 'unbalanced' (fixed mode, all counterweights zero) or 'fixed'."""
    if result.mode == 'balanced':
        return 'balanced'
    return 'fixed' if np.any(result.counterweights) else 'unbalanced'


def plan_label(result):
    """Return the legend label of a plan: its name and objective J (eq. 32)."""
    return f'{plan_name(result)}, J = {result.objective:.4f} (N m)$^2$ s'


def task_title(result):
    """Return the task of a plan as a short title: start, goal and motion time."""
    return (f'{_point(result.start)} \u2192 {_point(result.goal)} m in '
            f'{result.final_time:g} s')


def plot_position(*results, samples=SAMPLES):
    """
    Plot the end-effector position X(t) of each plan, one axes per coordinate (Figs 4, 10).

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each curve.

    Returns
    -------
    matplotlib.figure.Figure

    """
    return _plot_components(results, samples, 'X', 'position', 'm')


def plot_velocity(*results, samples=SAMPLES):
    """
    Plot the end-effector velocity X_dot(t) of each plan, one axes per axis (Figs 5, 11).

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each curve.

    Returns
    -------
    matplotlib.figure.Figure

    """
    return _plot_components(results, samples, 'X_dot', 'velocity', 'm/s')


def plot_torques(*results, samples=SAMPLES):
    """
    Plot the motor torque tau_i(t) of each pulley, one axes per pulley (Figs 6-8, 12-14).

    The lines +-tau_max show the motor limit (when finite) and the intervals where it is
    active are shaded in the plan's colour.

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each curve.

    Returns
    -------
    matplotlib.figure.Figure

    """
    results, trajectories = _check(results, samples)
    n = results[0].robot.n_cables
    fig, axes = _figure_row(n)
    for i, ax in enumerate(axes):
        for result, tr in zip(results, trajectories):
            ax.plot(tr.t, tr.tau[i], label=plan_label(result), gid=plan_name(result),
                    **STYLES[plan_name(result)])
        ax.axhline(0.0, color='0.6', linewidth=0.8)
        tau_max = results[0].robot.tau_max[i]
        if np.isfinite(tau_max):
            for sign in (1.0, -1.0):
                ax.axhline(sign * tau_max, color='0.3', linestyle=':', gid='max_torque',
                           label=fr'$\pm\tau_{{max}}$ = {tau_max:g} N m' if sign > 0 else None)
        _shade_active(ax, results, i, ('max_torque',))
        ax.set_title(f'pulley {i + 1}')
        ax.set_ylabel(fr'torque $\tau_{{{i + 1}}}$ (N m)')
    _legend_of_all(axes)
    fig.suptitle(f'Pulley torques, {task_title(results[0])}')
    return fig


def plot_tensions(*results, samples=SAMPLES):
    """
    Plot the tension T_i(t) of each cable (eq. 15) with the tension limits (Figs 9, 15).

    The grey bands beyond the lines (the robot's ``min_tension`` and ``max_tension``) are
    where a cable would go slack or be overloaded; the time intervals where a limit is
    active are shaded in the plan's colour; a marker shows the smallest tension of each
    plan and cable.

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each curve.

    Returns
    -------
    matplotlib.figure.Figure

    """
    results, trajectories = _check(results, samples)
    robot = results[0].robot
    fig, axes = _figure_row(robot.n_cables)
    for i, ax in enumerate(axes):
        for result, tr in zip(results, trajectories):
            name = plan_name(result)
            ax.plot(tr.t, tr.T[i], label=plan_label(result), gid=name, **STYLES[name])
            T_min, t_min = result.min_tension[i], result.min_tension_time[i]
            ax.plot([t_min], [T_min], marker='o', markersize=5, linestyle='none',
                    color=STYLES[name]['color'], gid=f'{name}:min')
            late = t_min > 0.75 * result.final_time
            ax.annotate(f'min {fixed(T_min, ".2f")} N', (t_min, T_min), textcoords='offset points',
                        xytext=(-7 if late else 7, -3), ha='right' if late else 'left',
                        va='top', fontsize='small', color=STYLES[name]['color'],
                        bbox={'facecolor': 'white', 'edgecolor': 'none', 'alpha': 0.8,
                              'pad': 1.0})
        bottom, top = ax.get_ylim()
        margin = 0.08 * (top - bottom)
        if np.isfinite(robot.min_tension):
            ax.axhline(robot.min_tension, color='0.3', linestyle=':', gid='min_tension',
                       label=f'min tension {robot.min_tension:g} N')
            bottom = min(bottom, robot.min_tension - margin)
            ax.axhspan(bottom - margin, robot.min_tension, color='0.88', zorder=0,
                       gid='beyond:min_tension', label=OUT_OF_LIMITS)
        if np.isfinite(robot.max_tension):
            ax.axhline(robot.max_tension, color='0.3', linestyle='--', gid='max_tension',
                       label=f'max tension {robot.max_tension:g} N')
            top = max(top, robot.max_tension + margin)
            ax.axhspan(robot.max_tension, top + margin, color='0.88', zorder=0,
                       gid='beyond:max_tension', label=OUT_OF_LIMITS)
        ax.set_ylim(bottom, top)
        _shade_active(ax, results, i, ('min_tension', 'max_tension'))
        ax.set_title(f'cable {i + 1}')
        ax.set_ylabel(f'tension $T_{{{i + 1}}}$ (N)')
    _legend_of_all(axes)
    fig.suptitle(f'Cable tensions, {task_title(results[0])}')
    return fig


def _legend_of_all(axes):
    """Put on the first axes a legend of every label of all `axes`, each once."""
    entries = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    axes[0].legend(list(entries.values()), list(entries), loc='best', fontsize='small')


def plot_cable_speeds(*results, samples=SAMPLES):
    """
    Plot the cable speed L_dot_i(t) = (J X_dot)_i of each cable (eq. 3) with its limit.

    The lines +-v_max show the motor speed limit ``max_speed`` (when finite; the pulley
    turns at L_dot / r) and the intervals where it is active are shaded in the plan's colour.

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each curve.

    Returns
    -------
    matplotlib.figure.Figure

    """
    results, trajectories = _check(results, samples)
    robot = results[0].robot
    fig, axes = _figure_row(robot.n_cables)
    for i, ax in enumerate(axes):
        for result, tr in zip(results, trajectories):
            ax.plot(tr.t, tr.L_dot[i], label=plan_label(result), gid=plan_name(result),
                    **STYLES[plan_name(result)])
        ax.axhline(0.0, color='0.6', linewidth=0.8)
        v_max = robot.v_max[i]
        if np.isfinite(v_max):
            for sign in (1.0, -1.0):
                ax.axhline(sign * v_max, color='0.3', linestyle=':', gid='max_speed',
                           label=fr'$\pm v_{{max}}$ = {v_max:g} m/s' if sign > 0 else None)
        _shade_active(ax, results, i, ('max_speed',))
        ax.set_title(f'cable {i + 1}')
        ax.set_ylabel(fr'cable speed $\dot L_{{{i + 1}}}$ (m/s)')
    _legend_of_all(axes)
    fig.suptitle(f'Cable speeds, {task_title(results[0])}')
    return fig


def _shade_active(ax, results, cable, limits):
    """Shade, in each plan's colour, the time intervals where one of `limits` is active."""
    for result in results:
        name = plan_name(result)
        for arc in result.active_limits:
            if arc['limit'] in limits and arc['cable'] == cable + 1:
                end = max(arc['t_end'], arc['t_start'] + 1e-3 * result.final_time)
                ax.axvspan(arc['t_start'], end, color=STYLES[name]['color'], alpha=0.15,
                           zorder=0, gid=f"{name}:active:{arc['limit']}",
                           label=f'limit active, {name}')


def plot_robot(*results, samples=SAMPLES):
    """
    Draw the robot in 3-D: anchors, cables at start and goal, paths and counterweights.

    Each counterweight hangs beside its pulley, labelled with its mass, at its height at
    the start (filled square) and at the goal (open square) of the motion:
    z_i = c_i + (L_i - L0_i) (eq. 7). The paper leaves the length of the counterweight's
    cable, and so c_i, open: here it puts the middle of the counterweight's travel during
    the motion halfway between the floor (z = 0) and the pulley, so that it hangs above the
    floor. The shadows of the paths and of the frame lie on the floor. The counterweights
    shown are those of the last plan that has any. Axes are to scale.

    Parameters
    ----------
    *results : PlanResult
        Successful plans of the same task.
    samples : int
        Uniform samples of each path.

    Returns
    -------
    matplotlib.figure.Figure

    """
    results, trajectories = _check(results, samples)
    first, robot = results[0], results[0].robot
    P = robot.P
    weighted = [(r, tr) for r, tr in zip(results, trajectories) if np.any(r.counterweights)]
    hanging = _counterweight_points(*weighted[-1]) if weighted else None
    points = [P, first.start[None], first.goal[None], np.zeros((1, 3))]
    points += [tr.X.T for tr in trajectories] + list(hanging or ())
    low, high = np.min(np.vstack(points), axis=0), np.max(np.vstack(points), axis=0)
    pad = 0.05 * np.max(high - low)
    low, high = low - pad, high + pad
    floor = FLOOR_Z

    fig = _new_figure(9.0, 7.0, layout=None)
    ax = fig.add_axes((0.0, 0.0, 0.76, 0.94), projection='3d')
    ring = np.vstack([P, P[:1]])
    ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color='0.5', linewidth=0.8, gid='frame')
    ax.plot(ring[:, 0], ring[:, 1], np.full(len(ring), floor), color='0.75', linewidth=0.8,
            gid='frame:floor')
    for p in P:
        ax.plot([p[0], p[0]], [p[1], p[1]], [floor, p[2]], color='0.75', linewidth=0.8)
    ax.plot(P[:, 0], P[:, 1], P[:, 2], 'k^', markersize=7, linestyle='none', gid='anchors',
            label='pulleys $P_i$')
    for i, p in enumerate(P):
        ax.text(p[0], p[1], p[2] + 0.08, f'$P_{{{i + 1}}}$', ha='center')
    for X, style, when in ((first.start, '-', 'start'), (first.goal, '--', 'goal')):
        for i, p in enumerate(P):
            ax.plot([p[0], X[0]], [p[1], X[1]], [p[2], X[2]], color='0.3', linestyle=style,
                    linewidth=0.9, gid=f'cable:{when}:{i}',
                    label=f'cables at {when}' if i == 0 else None)
    for result, tr in zip(results, trajectories):
        name = plan_name(result)
        ax.plot(*tr.X, linewidth=2.2, label=f'end-effector path, {name}', gid=name,
                **STYLES[name])
        ax.plot(tr.X[0], tr.X[1], np.full(tr.t.size, floor), linewidth=1.0, alpha=0.45,
                gid=f'{name}:floor', **STYLES[name])
    ax.plot(*first.start[:, None], 'ko', markersize=6, gid='start')
    ax.plot(*first.goal[:, None], 'k*', markersize=11, gid='goal')
    ax.text(*(first.start + [0.0, 0.0, 0.08]), 'start', ha='center')
    ax.text(*(first.goal + [0.0, 0.0, -0.16]), 'goal', ha='center')
    if hanging:
        _draw_counterweights(ax, weighted[-1][0], *hanging)
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_zlim(low[2], high[2])
    ax.set_box_aspect(high - low)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_zlabel('z (m)')
    ax.view_init(elev=VIEW_ELEVATION, azim=VIEW_AZIMUTH)
    ax.set_proj_type('ortho')
    fig.legend(*ax.get_legend_handles_labels(), loc='center right', fontsize='small')
    fig.suptitle(f'Robot and end-effector path, {task_title(first)}')
    return fig


def write_figures(unbalanced, balanced, out_dir, *, samples=SAMPLES, dpi=DPI):
    """
    Write the PNG figures comparing the unbalanced and the balanced plan of one task.

    Parameters
    ----------
    unbalanced, balanced : PlanResult
        Successful plans of the same task: fixed mode with zero counterweights, and
        balanced mode.
    out_dir : str or os.PathLike
        Directory for the figures, created if missing.
    samples : int
        Uniform samples of each curve.
    dpi : int
        Resolution of the PNGs.

    Returns
    -------
    list of str
        Paths of the written files, ``<out_dir>/<name>.png`` for each name of `FIGURES`.

    """
    require_matplotlib()
    makers = {'position': plot_position, 'velocity': plot_velocity, 'torque': plot_torques,
              'tension': plot_tensions, 'cable_speed': plot_cable_speeds,
              'robot_3d': plot_robot}
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name in FIGURES:
        fig = makers[name](unbalanced, balanced, samples=samples)
        path = os.path.join(os.fspath(out_dir), f'{name}.png')
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def _check(results, samples):
    """Check that `results` are successful plans of one task; return them and samples."""
    if not results:
        raise ValueError('at least one PlanResult is needed')
    first = results[0]
    for result in results:
        if not result.success:
            raise ValueError(f'cannot plot a failed plan ({result.status}): {result.message}')
        same = (result.robot == first.robot and result.final_time == first.final_time
                and np.array_equal(result.start, first.start)
                and np.array_equal(result.goal, first.goal))
        if not same:
            raise ValueError('all plans must be of the same task: robot, start, goal and '
                             'final time')
    return results, [result.sample(samples) for result in results]


def _new_figure(width, height, layout='constrained'):
    """Return an empty Figure of the given size (inches) on an Agg canvas."""
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _figure_row(n):
    """Return a Figure with n axes in a row sharing the time axis, and the axes."""
    fig = _new_figure(4.0 * n, 3.6)
    axes = fig.subplots(1, n, sharex=True, squeeze=False)[0]
    for ax in axes:
        ax.set_xlabel('time t (s)')
        ax.grid(True, alpha=0.3)
    return fig, axes


def _plot_components(results, samples, field, quantity, unit):
    """Plot the x, y, z rows of Trajectory field `field` of each plan, one axes per row."""
    results, trajectories = _check(results, samples)
    fig, axes = _figure_row(3)
    dot = r'\dot' if field == 'X_dot' else ''
    for k, ax in enumerate(axes):
        for result, tr in zip(results, trajectories):
            name = plan_name(result)
            ax.plot(tr.t, getattr(tr, field)[k], label=plan_label(result), gid=name,
                    **STYLES[name])
        symbol = f'${dot}{{{COMPONENTS[k]}}}$'
        ax.set_title(f'{COMPONENTS[k]} {quantity}')
        ax.set_ylabel(f'{symbol} ({unit})')
    axes[0].legend(loc='best', fontsize='small')
    fig.suptitle(f'End-effector {quantity}, {task_title(results[0])}')
    return fig


def _counterweight_points(result, trajectory):
    """Return where the counterweights hang at start and at goal, each (n, 3): `plot_robot`."""
    robot = result.robot
    P, L0 = robot.P, robot.L0
    d = np.hypot(P[:, 0], P[:, 1])
    outward = np.zeros_like(P)
    outward[d > 0.0, :2] = P[d > 0.0, :2] / d[d > 0.0, None]
    # The counterweight's cable leaves the pulley on its outer side, 2 r from the inner one.
    beside = P + 2.0 * robot.pulley_radius * outward
    travel = trajectory.L - L0[:, None]                 # z_i - c_i along the motion
    c = 0.5 * (FLOOR_Z + P[:, 2]) - 0.5 * (travel.min(axis=1) + travel.max(axis=1))
    at_start, at_goal = beside.copy(), beside.copy()
    at_start[:, 2] = c + travel[:, 0]
    at_goal[:, 2] = c + travel[:, -1]
    return at_start, at_goal


def _draw_counterweights(ax, result, at_start, at_goal):
    """Draw each counterweight below its pulley at start and goal, labelled in kg."""
    color = 'tab:purple'
    for i, mc in enumerate(result.counterweights):
        s, g = at_start[i], at_goal[i]
        size = 4.0 + 3.0 * math.sqrt(mc)
        ax.plot([s[0], s[0]], [s[1], s[1]], [result.robot.P[i, 2], min(s[2], g[2])],
                color=color, linewidth=0.9, gid=f'counterweight_cable:{i}')
        ax.plot([s[0]], [s[1]], [s[2]], marker='s', linestyle='none', color=color,
                markersize=size, gid=f'counterweight:start:{i}',
                label='counterweights at start' if i == 0 else None)
        ax.plot([g[0]], [g[1]], [g[2]], marker='s', linestyle='none', color=color,
                markerfacecolor='white', markersize=size, gid=f'counterweight:goal:{i}',
                label='counterweights at goal' if i == 0 else None)
        ax.text(s[0], s[1], min(s[2], g[2]) - 0.15, f'$mc_{{{i + 1}}}$ = {mc:.3f} kg',
                color=color, ha='center', fontsize='small',
                bbox={'facecolor': 'white', 'edgecolor': 'none', 'alpha': 0.7, 'pad': 1.0})


def _point(v):
    return '(' + ', '.join(f'{x:g}' for x in v) + ')'
