"""Pictures (matplotlib, headless Agg): a run like the paper's Fig. 2, basin slices, sweeps."""

from __future__ import annotations

import os

from k4_formation_agent.core.geometry import EDGE_LABELS, EDGES
import numpy as np

__all__ = ['plot_basin_slice', 'plot_run', 'plot_sweep']

_COLORS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red')


def _pyplot():
    # matplotlib is imported on first use, for start-up: the nodes import this package
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt   # deferred for start-up, after choosing the backend
    return plt


def _save(plt, fig, path: str, title: str, bottom: float = 0.0) -> None:
    """Title, lay out (leaving ``bottom`` of the height free), write the PNG, free the figure."""
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(trajectory: np.ndarray, path: str, title: str = '',
             virtual_agent: int | None = 3, safety_distance: float = 0.0) -> None:
    """
    Three panels: trajectories in the plane, |e_ij(t)| (log), p_4z(t).

    :param trajectory: ``(n, 22)`` rows (step, t, p1x..p4y, z, e12..e34, th1..th4, law) from
        :class:`k4_formation_sim.recording.Trajectory`.  Headings that are not all zero are
        drawn as arrows along the path (the robots' x-axes).  A hybrid run's switch (the law
        column going from 0 to 1) is marked in every panel.
    :param path: PNG file to write.
    :param virtual_agent: 0-based, or None for the gradient law (no z panel content).
    :param safety_distance: D [m]; when > 0 the final positions get disks of diameter D (two
        disks touch when a pair is at D) and the distance panel the closest pair distance
        over time against D, its minimum marked.
    """
    plt = _pyplot()
    t = trajectory[:, 1]
    p = trajectory[:, 2:10].reshape(-1, 4, 2)
    z = trajectory[:, 10]
    err = np.abs(trajectory[:, 11:17])
    theta = trajectory[:, 17:21] if trajectory.shape[1] >= 21 else np.zeros((len(t), 4))
    law = trajectory[:, 21] if trajectory.shape[1] >= 22 else np.full(len(t), np.nan)
    switch = np.flatnonzero((law[1:] == 1.0) & (law[:-1] == 0.0))
    k_switch = int(switch[0]) + 1 if switch.size else None
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    span = float(np.ptp(p[:, :, :].reshape(-1, 2), axis=0).max()) or 1.0
    marks = np.unique(np.linspace(0, len(t) - 1, 8).astype(int))
    for i in range(4):
        ax.plot(p[:, i, 0], p[:, i, 1], color=_COLORS[i], lw=1.2, label=f'agent {i + 1}')
        ax.plot(*p[0, i], 'o', color=_COLORS[i], mfc='none', ms=8)
        ax.plot(*p[-1, i], 's', color=_COLORS[i], ms=8)
        if k_switch is not None:
            ax.plot(*p[k_switch, i], 'x', color=_COLORS[i], ms=9, mew=2)
        if np.any(theta[:, i] != 0.0):       # headings: arrows along the path
            ax.quiver(p[marks, i, 0], p[marks, i, 1], np.cos(theta[marks, i]),
                      np.sin(theta[marks, i]), color=_COLORS[i], angles='xy',
                      scale_units='xy', scale=1.0 / (0.08 * span), width=0.004)
    for i, j in EDGES:
        ax.plot(p[-1, [i, j], 0], p[-1, [i, j], 1], 'k:', lw=1)
    if safety_distance > 0:
        for i in range(4):
            ax.add_patch(plt.Circle(tuple(p[-1, i]), safety_distance / 2, color=_COLORS[i],
                                    fill=False, ls='--', lw=1))
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title('trajectories (o start, \u25a0 final, dotted: final edges'
                 + (', x switch)' if k_switch is not None else ')'))
    ax.legend(fontsize=8, loc='best')
    ax.grid(alpha=0.3)
    ax = axes[1]
    for k, lab in enumerate(EDGE_LABELS):
        ax.semilogy(t, np.maximum(err[:, k], 1e-16), lw=1.2, label=f'|e{lab}|')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('|d_ij(p) - d_ij| [m]')
    ax.set_title('distance errors')
    if k_switch is not None:
        for a in (axes[1], axes[2]):
            a.axvline(t[k_switch], color='k', ls='--', lw=1)
        ax.text(t[k_switch], ax.get_ylim()[1], ' switch to the gradient law', va='top',
                fontsize=8)
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3, which='both')
    if safety_distance > 0:
        _closest_approach(ax, t, p, safety_distance)
    ax = axes[2]
    if virtual_agent is not None:
        ax.plot(t, z, 'k', lw=1.4)
        ax.set_title(f'virtual coordinate of agent {virtual_agent + 1}')
    else:
        ax.set_title('gradient law: no virtual coordinate')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('p_z [m]')
    ax.grid(alpha=0.3)
    _save(plt, fig, path, title)


def _closest_approach(ax, t: np.ndarray, p: np.ndarray, safety_distance: float) -> None:
    """Draw the closest pair distance over time on a twin axis, D and the minimum marked."""
    i = [e[0] for e in EDGES]
    j = [e[1] for e in EDGES]
    closest = np.min(np.linalg.norm(p[:, i] - p[:, j], axis=-1), axis=-1)
    k = int(np.argmin(closest))
    twin = ax.twinx()
    twin.plot(t, closest, color='0.35', lw=1.2, label='closest pair')
    twin.axhline(safety_distance, color='tab:red', ls='--', lw=1,
                 label=f'safety distance D = {safety_distance:g} m')
    twin.plot(t[k], closest[k], 'v', color='tab:red', ms=8)
    twin.annotate(f' {closest[k]:.3g} m', (t[k], closest[k]), fontsize=8, va='top')
    twin.set_ylim(0.0, max(float(np.max(closest)), safety_distance) * 1.1)
    twin.set_ylabel('closest pair distance [m]')
    twin.legend(fontsize=8, loc='lower right')


def plot_basin_slice(panels: list[tuple[str, np.ndarray]],
                     extent: tuple[float, float, float, float],
                     fixed: np.ndarray, moving: int, path: str, title: str = '') -> None:
    """
    Outcome maps over the initial position of one agent, the others fixed.

    :param panels: (label, outcome grid ``(ny, nx)`` of 0 converged / 1 incorrect / 2 unsettled).
    :param extent: (xmin, xmax, ymin, ymax) [m] of the grid.
    :param fixed: ``(4, 2)`` initial positions; row ``moving`` is ignored.
    :param moving: 0-based agent whose initial position varies over the grid.
    """
    plt = _pyplot()
    from matplotlib.colors import ListedColormap   # deferred for start-up (see _pyplot)
    cmap = ListedColormap(['#4caf50', '#e53935', '#9e9e9e'])
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 5.6), squeeze=False)
    for ax, (label, grid) in zip(axes[0], panels):
        ax.imshow(grid, origin='lower', extent=extent, cmap=cmap, vmin=0, vmax=2,
                  interpolation='nearest')
        for i in range(4):
            if i != moving:
                ax.plot(*fixed[i], 'k^', ms=9)
                ax.annotate(f'{i + 1}', fixed[i], textcoords='offset points', xytext=(5, 5))
        frac = [float(np.mean(grid == k)) for k in range(3)]
        ax.set_title(f'{label}: converged {frac[0]:.1%}, incorrect {frac[1]:.1%}, '
                     f'unsettled {frac[2]:.1%}', fontsize=10)
        ax.set_xlabel(f'initial x of agent {moving + 1} [m]')
        ax.set_ylabel(f'initial y of agent {moving + 1} [m]')
    from matplotlib.patches import Patch           # deferred for start-up (see _pyplot)
    fig.legend(handles=[Patch(color=c, label=lab) for c, lab in zip(
        cmap.colors, ('converged', 'incorrect equilibrium', 'unsettled'))],
        loc='lower center', ncol=3, fontsize=9)
    _save(plt, fig, path, title, bottom=0.06)


def plot_sweep(rows: dict, x: str, y: str | None, value: str, path: str) -> None:
    """
    Draw a sweep's table over its axes: ``value`` averaged over the shapes and other axes.

    With ``y`` a heat map (x along, y up, each cell's mean printed in it); without, one line
    over ``x`` with the shapes' range shaded.  Axis values keep the table's order.
    """
    plt = _pyplot()
    table = [r for r in rows.values() if r.get(value) is not None]
    xs = list(dict.fromkeys(str(r[x]) for r in table))
    fig, ax = plt.subplots(figsize=(7.5, 5))
    if y is not None:
        ys = list(dict.fromkeys(str(r[y]) for r in table))
        grid = np.full((len(ys), len(xs)), np.nan)
        for j, yv in enumerate(ys):
            for i, xv in enumerate(xs):
                vals = [float(r[value]) for r in table if str(r[x]) == xv and str(r[y]) == yv]
                if vals:
                    grid[j, i] = float(np.mean(vals))
        im = ax.imshow(grid, origin='lower', aspect='auto', cmap='viridis')
        for j in range(len(ys)):
            for i in range(len(xs)):
                if np.isfinite(grid[j, i]):
                    ax.text(i, j, f'{grid[j, i]:.3g}', ha='center', va='center', color='w',
                            fontsize=8)
        ax.set_yticks(range(len(ys)), ys)
        ax.set_ylabel(y)
        fig.colorbar(im, ax=ax, label=value)
    else:
        mean, lo, hi = [], [], []
        for xv in xs:
            vals = [float(r[value]) for r in table if str(r[x]) == xv]
            mean.append(np.mean(vals))
            lo.append(np.min(vals))
            hi.append(np.max(vals))
        ax.plot(range(len(xs)), mean, 'o-', label=f'{value} (mean over shapes)')
        ax.fill_between(range(len(xs)), lo, hi, alpha=0.25, label='min..max over shapes')
        ax.set_ylabel(value)
        ax.legend(fontsize=9)
    ax.set_xticks(range(len(xs)), xs, rotation=30, ha='right')
    ax.set_xlabel(x)
    _save(plt, fig, path, f'{value} over {x}' + (f' and {y}' if y else ''))
