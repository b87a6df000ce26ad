"""trajectory.png: the world, the path, the trajectory coloured by mode, the SMZ circles."""

from __future__ import annotations

from pathlib import Path as FsPath
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # no display on a companion computer or in CI
import itertools

import matplotlib.pyplot as plt
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.patches import Circle, Polygon

from smz_rover.world.model import FleetScenario, Obstacle, Scenario

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from smz_rover.scenario.results import FleetResult, RunResult

FOLLOW = "#1f77b4"
AVOID = "#d62728"
PLAN = "#2ca02c"  # the planner's routes (thin), the last one thick
MAP = "0.7"  # the planner's occupied cells (light: they lie on the dark obstacles)


def plot_run(scenario: Scenario, result: RunResult, path: FsPath) -> None:
    fig = run_figure(scenario, result)
    fig.savefig(path)
    plt.close(fig)


def run_figure(scenario: Scenario, result: RunResult) -> Figure:
    """trajectory.png's figure (the caller saves and closes it)."""
    fig, ax = plt.subplots(figsize=(9, 6), dpi=110)
    # Axes: east to the right, north up, as a map.
    _draw_obstacles(ax, scenario.world.obstacles, result.duration_s)
    line = scenario.build_path().polyline_ne(0.1)
    ax.plot([e for _, e in line], [n for n, _ in line], "--", color="0.55", lw=1, label="path")
    _draw_planner(ax, result)
    rows = result.rows
    if len(rows) > 1:
        segs = [[(a.east, a.north), (b.east, b.north)] for a, b in itertools.pairwise(rows)]
        colours = [AVOID if a.avoiding else FOLLOW for a in rows[:-1]]
        ax.add_collection(LineCollection(segs, colors=colours, linewidths=2, zorder=3))
        ax.plot([], [], color=FOLLOW, lw=2, label="path following")
        ax.plot([], [], color=AVOID, lw=2, label="avoiding (SMZ)")
    for eng in result.engagements:
        ax.add_patch(
            Circle(
                (eng["east"], eng["north"]),
                result.r_s_m,
                fill=False,
                ls=":",
                color=AVOID,
                alpha=0.6,
                zorder=1,
            )
        )
    start = scenario.start
    ax.plot(start.east, start.north, "o", color="green", ms=8, label="start", zorder=4)
    if rows:
        ax.plot(rows[-1].east, rows[-1].north, "s", color="black", ms=7, label="end", zorder=4)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(alpha=0.3)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(
        f"{result.name}: {result.outcome} in {result.duration_s:.1f} s, "
        f"min clearance {result.min_clearance_m:.2f} m, r_S {result.r_s_m:.2f} m"
    )
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def _draw_planner(ax: Axes, result: RunResult) -> None:
    """The planner's last map (its occupied cells, to scale), the routes the run kept
    (thin) and the last route (thick); nothing without the planner."""
    if result.map_ne:
        h = 0.5 * result.map_cell_m
        cells = [[(e - h, n - h), (e + h, n - h), (e + h, n + h), (e - h, n + h)]
                 for n, e in result.map_ne]  # fmt: skip
        # An edge as wide as a pixel or two: 5 cm cells stay visible on a 30 m map.
        ax.add_collection(PolyCollection(cells, facecolors=MAP, edgecolors=MAP, linewidths=0.6,
                                         zorder=2.5))  # fmt: skip
        ax.plot([], [], "s", color=MAP, ms=5, label="planner map (last)")
    routes = [p.waypoints_ne for p in result.plans if len(p.waypoints_ne) > 1]
    if routes:
        segs = [[(e, n) for n, e in r] for r in routes]
        ax.add_collection(LineCollection(segs, colors=PLAN, linewidths=0.7, alpha=0.45, zorder=2.6))
        ax.plot([], [], color=PLAN, lw=0.7, alpha=0.6, label="planned routes")
    final = result.final_plan
    if final is not None and len(final.waypoints_ne) > 1:
        ax.plot([e for _, e in final.waypoints_ne], [n for n, _ in final.waypoints_ne],
                color=PLAN, lw=2.2, zorder=3.5, label=f"last plan ({final.status})")  # fmt: skip


TRACK_SNAPSHOTS = 6  # a moving obstacle drawn this many times along its track


def obstacle_track(ob: Obstacle, t_end: float, n: int = TRACK_SNAPSHOTS) -> list[float]:
    """When to draw an obstacle: once for a static one (at its appearance), else ``n``
    instants from its appearance to its vanishing or the end of the run."""
    t0 = ob.appear_s
    if not any(ob.velocity):
        return [t0]
    t1 = max(min(ob.vanish_s, t_end), t0)
    return [t0 + (t1 - t0) * k / (n - 1) for k in range(n)]


def _moved(points: list[tuple[float, float]], ob: Obstacle, t: float) -> list[tuple[float, float]]:
    vn, ve = ob.velocity
    return [(n + vn * t, e + ve * t) for n, e in points]


def _draw_obstacles(ax: Axes, obstacles: list[Obstacle], t_end: float = 0.0) -> None:
    """Obstacles as the run saw them: a moving one along its track (faint at first, solid
    at the end of the run or when it vanished, its centre's path dotted, times marked);
    a timed one labelled with when it was there."""
    for ob in obstacles:
        times = obstacle_track(ob, t_end)
        for k, t in enumerate(times):
            alpha = 1.0 if len(times) == 1 else 0.2 + 0.8 * k / (len(times) - 1)
            if ob.circle is not None:
                ((n, e),) = _moved([(ob.circle.center[0], ob.circle.center[1])], ob, t)
                ax.add_patch(Circle((e, n), ob.circle.radius, color="0.25", alpha=alpha, zorder=2))
            elif ob.polygon is not None:
                pts = _moved([(p[0], p[1]) for p in ob.polygon], ob, t)
                ax.add_patch(Polygon([(e, n) for n, e in pts], color="0.25", alpha=alpha, zorder=2))
            elif ob.wall is not None:
                pts = _moved([(p[0], p[1]) for p in ob.wall], ob, t)
                ax.plot([e for _, e in pts], [n for n, _ in pts], color="0.1", lw=2, alpha=alpha,
                        zorder=2)  # fmt: skip
        anchor = _anchor(ob)
        if len(times) > 1:
            ve, vn = ob.velocity[1], ob.velocity[0]
            xs = [anchor[0] + ve * t for t in times]
            ys = [anchor[1] + vn * t for t in times]
            ax.plot(xs, ys, ":", color="0.4", lw=1, zorder=2)
            for t, x, y in ((times[0], xs[0], ys[0]), (times[-1], xs[-1], ys[-1])):
                ax.annotate(f"t={t:.0f}s", xy=(x, y), fontsize=7, color="0.3")
        elif ob.vanish_s < float("inf") or ob.appear_s > 0:
            until = "" if ob.vanish_s == float("inf") else f"{ob.vanish_s:g}"
            ax.annotate(f"t {ob.appear_s:g}-{until} s", xy=anchor, fontsize=7, color="0.4")


def plot_fleet(fleet: FleetScenario, result: FleetResult, path: FsPath) -> None:
    """All rovers on one map (a colour each, thick where the SMZ is engaged, a footprint
    circle where the closest pair was closest) above the closest pair's gap over time."""
    fig, (ax, sep) = plt.subplots(
        2, 1, figsize=(9, 9), dpi=110, gridspec_kw={"height_ratios": [3, 1]}
    )
    _draw_obstacles(
        ax, fleet.world.obstacles, max((r.rows[-1].t for r in result.rovers if r.rows), default=0.0)
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (rover, run) in enumerate(zip(fleet.rovers, result.rovers, strict=True)):
        colour = colours[k % len(colours)]
        sc = fleet.rover_scenario(k)
        line = sc.build_path().polyline_ne(0.1)
        ax.plot([e for _, e in line], [n for n, _ in line], "--", color=colour, lw=0.8, alpha=0.6)
        rows = run.rows
        if len(rows) > 1:
            segs = [[(a.east, a.north), (b.east, b.north)] for a, b in itertools.pairwise(rows)]
            widths = [3.5 if a.avoiding else 1.5 for a in rows[:-1]]
            ax.add_collection(LineCollection(segs, colors=colour, linewidths=widths, zorder=3))
        ax.plot([], [], color=colour, lw=2, label=f"{rover.id}: {run.outcome}")
        ax.plot(rover.start.east, rover.start.north, "o", color=colour, ms=7, zorder=4)
        if rows:
            ax.plot(rows[-1].east, rows[-1].north, "s", color=colour, ms=6, zorder=4)
        # Where the closest pair was closest: both footprints, to scale.
        if rover.id in result.min_pair and rows:
            at = min(rows, key=lambda r: abs(r.t - result.min_t))
            radius = sc.vehicle.footprint_radius_m
            ax.add_patch(Circle((at.east, at.north), radius, fill=False, color=colour, zorder=5))
    ax.plot([], [], color="0.3", lw=3.5, label="avoiding (SMZ)")
    ax.set_aspect("equal", adjustable="datalim")  # a fleet on one line still fills the map
    ax.autoscale_view()
    ax.grid(alpha=0.3)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(
        f"{result.name} (fleet {'on' if result.fleet_enabled else 'off'}): {result.outcome}; "
        f"closest {'-'.join(result.min_pair)} {result.min_distance_m:.2f} m at "
        f"t = {result.min_t:.1f} s"
    )
    ax.legend(loc="best", fontsize=8)
    if result.separation:
        sep.plot([s[0] for s in result.separation], [s[2] for s in result.separation], lw=1.5)
    sep.axhline(0.0, color=AVOID, lw=1, label="collision (footprints touch)")
    sep.axhline(result.required_gap_m, color="green", ls="--", lw=1, label="B_S")
    # The interesting part is near zero: a gap of metres needs no resolution.
    low = min((s[2] for s in result.separation), default=0.0)
    sep.set_ylim(min(-0.5, low - 0.2), max(3.0, result.required_gap_m + 2.5))
    sep.set_xlabel("t (s)")
    sep.set_ylabel("closest pair: gap (m)")
    sep.grid(alpha=0.3)
    sep.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _anchor(ob: object) -> tuple[float, float]:
    circle = getattr(ob, "circle", None)
    if circle is not None:
        return (circle.center[1], circle.center[0])
    pts = getattr(ob, "polygon", None) or getattr(ob, "wall", None) or [(0.0, 0.0)]
    return (pts[0][1], pts[0][0])
