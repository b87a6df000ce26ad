"""Telemetry reports -> Foxglove messages: one pure mapping for MCAP, live and bridge.

The inputs are the telemetry reports of docs/telemetry.md (the JSON objects the
zenoh publisher puts: state, ranges, path, event), so a recording, the live server
of a rover and the dashboard's zenoh bridge show exactly the same thing. Needs the
``foxglove-sdk`` package (the ``record`` extra); nothing here does I/O.

Frames: ``map`` is the service's local frame as Foxglove expects it (x east, y north,
z up: ENU, so a top-down 3D view is a map with north up); each rover is a child frame
named after its vehicle id. Topics follow the zenoh key space (``smz/<id>/...``);
docs/records.md lists them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from smz_rover.telemetry import keys

MAP_FRAME = "map"
WORLD_TOPIC = "sim/world/obstacles"  # the simulator's world: scenario runs only
_CIRCLE_SEGMENTS = 48
_OBSTACLE_HEIGHT_M = 0.5
_FAILSAFE_LEVELS = {"failsafe": LogLevel.Error, "link": LogLevel.Warning, "pose": LogLevel.Warning}

PATH_COLOR = Color(r=0.55, g=0.55, b=0.55, a=1.0)
SMZ_COLOR = Color(r=0.84, g=0.15, b=0.16, a=0.9)
TARGET_COLOR = Color(r=0.12, g=0.47, b=0.71, a=1.0)
OBSTACLE_COLOR = Color(r=0.25, g=0.25, b=0.25, a=1.0)
PLAN_COLOR = Color(r=0.17, g=0.63, b=0.17, a=1.0)  # the planner's route
MAP_COLOR = Color(r=0.49, g=0.52, b=0.55, a=0.85)  # the planner's occupied cells
_MAP_HEIGHT_M = 0.05

Message = Any  # a foxglove.messages object, or a dict for a JSON channel
Topics = list[tuple[str, Message]]


def topic(vehicle_id: str, leaf: str) -> str:
    return keys.vehicle_key(vehicle_id, leaf)


def stamp_ns(seconds: float) -> int:
    return max(round(seconds * 1e9), 0)


def _timestamp(seconds: float) -> Timestamp:
    ns = stamp_ns(seconds)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def enu(north: float, east: float) -> Point3:
    return Point3(x=float(east), y=float(north), z=0.0)


def yaw_quaternion(heading_deg: float) -> Quaternion:
    """A compass heading (clockwise from north) as a rotation about ENU's z (up)."""
    yaw = math.pi / 2.0 - math.radians(heading_deg)
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _finite(*values: Any) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


def _number(value: Any) -> float | None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return float(value) if ok else None


def has_pose(state: dict[str, Any]) -> bool:
    return _finite(state.get("north"), state.get("east"), state.get("heading_deg"))


def state_stamp(state: dict[str, Any]) -> float:
    """The time a state was true: its ``stamp`` (Unix, the simulator's in lockstep)."""
    stamp = _number(state.get("stamp"))
    if stamp is None:
        stamp = _number(state.get("t"))
    return stamp if stamp is not None else 0.0


def clearance_m(state: dict[str, Any], ranges: dict[str, Any] | None) -> float | None:
    """Measured clearance: the nearest range point minus the footprint (None without)."""
    if ranges is None or not has_pose(state):
        return None
    pts = np.asarray(ranges.get("points_ne") or [], dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return None
    d = np.hypot(pts[:, 0] - float(state["north"]), pts[:, 1] - float(state["east"]))
    return float(d.min()) - float(state.get("footprint_m") or 0.0)


def plot_numbers(state: dict[str, Any], ranges: dict[str, Any] | None) -> dict[str, Any]:
    """What an operator plots: speeds, wheels against their limit, clearance, flags
    as 0/1 (a plot panel cannot draw a string)."""
    return {
        "t": state.get("t"),
        "u": state.get("u"),
        "r": state.get("r"),
        "w_left": state.get("w_left"),
        "w_right": state.get("w_right"),
        "w_max": state.get("w_max"),
        "clearance_m": clearance_m(state, ranges),
        "cross_track_m": state.get("cross_track_m"),
        "r_s": state.get("r_s"),
        "avoiding": int(bool(state.get("avoiding"))),
        "engaged": int(bool(state.get("engaged"))),
        "failsafe": int(state.get("failsafe") is not None),
        "link_up": int(state.get("link") == "up"),
    }


def state_messages(vehicle_id: str, state: dict[str, Any], ranges: dict[str, Any] | None) -> Topics:
    """One state report (and the ranges sampled with it): the rover's frame and pose,
    the SMZ scene, the plottable numbers and the report itself."""
    out: Topics = [(topic(vehicle_id, keys.STATE), state)]
    out.append((topic(vehicle_id, "telemetry/plot"), plot_numbers(state, ranges)))
    if not has_pose(state):
        return out
    ts = _timestamp(state_stamp(state))
    north, east, heading = float(state["north"]), float(state["east"]), state["heading_deg"]
    rotation = yaw_quaternion(heading)
    position = Vector3(x=east, y=north, z=0.0)
    out.append(
        (
            topic(vehicle_id, "telemetry/tf"),
            FrameTransform(
                timestamp=ts,
                parent_frame_id=MAP_FRAME,
                child_frame_id=vehicle_id,
                translation=position,
                rotation=rotation,
            ),
        )
    )
    out.append(
        (
            topic(vehicle_id, "telemetry/pose"),
            PoseInFrame(
                timestamp=ts,
                frame_id=MAP_FRAME,
                pose=Pose(position=position, orientation=rotation),
            ),
        )
    )
    out.append((topic(vehicle_id, "telemetry/smz"), smz_scene(vehicle_id, state, ts)))
    return out


def smz_scene(vehicle_id: str, state: dict[str, Any], ts: Timestamp) -> SceneUpdate:
    """The active target (a small sphere), and while avoiding C_OA with its SMZ circle
    of radius r_S. One entity per rover, replaced by every update."""
    spheres: list[SpherePrimitive] = []
    lines: list[LinePrimitive] = []
    target = state.get("target_ne")
    if isinstance(target, list) and len(target) == 2 and _finite(*target):
        spheres.append(_sphere(target[0], target[1], 0.15, TARGET_COLOR))
    c_oa, r_s = state.get("c_oa_ne"), state.get("r_s")
    if state.get("avoiding") and isinstance(c_oa, list) and len(c_oa) == 2 and _finite(*c_oa):
        spheres.append(_sphere(c_oa[0], c_oa[1], 0.1, SMZ_COLOR))
        radius = _number(r_s)
        if radius is not None:
            lines.append(_circle(c_oa[0], c_oa[1], radius, SMZ_COLOR))
    entity = SceneEntity(
        timestamp=ts,
        frame_id=MAP_FRAME,
        id=f"{vehicle_id}/smz",
        spheres=spheres,
        lines=lines,
    )
    return SceneUpdate(entities=[entity])


def _sphere(north: float, east: float, diameter: float, color: Color) -> SpherePrimitive:
    return SpherePrimitive(
        pose=Pose(position=Vector3(x=float(east), y=float(north), z=0.0)),
        size=Vector3(x=diameter, y=diameter, z=diameter),
        color=color,
    )


def _circle(north: float, east: float, radius: float, color: Color) -> LinePrimitive:
    points = [
        enu(
            north + radius * math.cos(2 * math.pi * k / _CIRCLE_SEGMENTS),
            east + radius * math.sin(2 * math.pi * k / _CIRCLE_SEGMENTS),
        )
        for k in range(_CIRCLE_SEGMENTS)
    ]
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop, thickness=0.04, points=points, color=color
    )


def ranges_message(vehicle_id: str, state: dict[str, Any], ranges: dict[str, Any]) -> Topics:
    """The range readings as world points (x, y, z float32) in ``map``."""
    pts = np.asarray(ranges.get("points_ne") or [], dtype=np.float64).reshape(-1, 2)
    xyz = np.zeros((pts.shape[0], 3), dtype="<f4")
    xyz[:, 0], xyz[:, 1] = pts[:, 1], pts[:, 0]
    float32 = PackedElementFieldNumericType.Float32
    cloud = PointCloud(
        timestamp=_timestamp(state_stamp(state)),
        frame_id=MAP_FRAME,
        pose=Pose(orientation=Quaternion(w=1.0)),
        point_stride=12,
        fields=[
            PackedElementField(name=axis, offset=4 * k, type=float32)
            for k, axis in enumerate("xyz")
        ],
        data=xyz.tobytes(),
    )
    return [(topic(vehicle_id, keys.RANGES), cloud)]


def trail_message(
    vehicle_id: str, stamp: float, trail: Sequence[tuple[float, float, float]]
) -> Topics:
    """``PosesInFrame`` of the rover's recent (north, east, heading_deg) poses."""
    poses = [
        Pose(position=Vector3(x=e, y=n, z=0.0), orientation=yaw_quaternion(h)) for n, e, h in trail
    ]
    msg = PosesInFrame(timestamp=_timestamp(stamp), frame_id=MAP_FRAME, poses=poses)
    return [(topic(vehicle_id, "telemetry/trail"), msg)]


def path_message(vehicle_id: str, path: dict[str, Any], stamp: float) -> Topics:
    """The path the service follows (a path report) as a line in the 3D scene."""
    points = [enu(n, e) for n, e in path.get("points_ne") or []]
    kind = LinePrimitiveLineType.LineLoop if path.get("closed") else LinePrimitiveLineType.LineStrip
    entity = SceneEntity(
        timestamp=_timestamp(stamp),
        frame_id=MAP_FRAME,
        id=f"{vehicle_id}/path",
        lines=[LinePrimitive(type=kind, thickness=0.05, points=points, color=PATH_COLOR)],
    )
    return [(topic(vehicle_id, keys.PATH), SceneUpdate(entities=[entity]))]


def plan_message(vehicle_id: str, plan: dict[str, Any], stamp: float) -> Topics:
    """The planner's route (a plan report) as a line in the 3D scene (none: no line)."""
    points = [enu(n, e) for n, e in plan.get("waypoints_ne") or []]
    lines = [
        LinePrimitive(
            type=LinePrimitiveLineType.LineStrip, thickness=0.06, points=points, color=PLAN_COLOR
        )
    ]
    entity = SceneEntity(
        timestamp=_timestamp(stamp),
        frame_id=MAP_FRAME,
        id=f"{vehicle_id}/plan",
        lines=lines if len(points) > 1 else [],
    )
    return [(topic(vehicle_id, keys.PLAN), SceneUpdate(entities=[entity]))]


def map_message(vehicle_id: str, planner_map: dict[str, Any], stamp: float) -> Topics:
    """The planner's occupied cells (a map report) as flat squares of their size."""
    side = float(planner_map.get("cell_m") or 0.0)
    size = Vector3(x=side, y=side, z=_MAP_HEIGHT_M)
    cubes = [
        CubePrimitive(
            pose=Pose(position=Vector3(x=float(e), y=float(n), z=0.5 * _MAP_HEIGHT_M)),
            size=size,
            color=MAP_COLOR,
        )
        for n, e in planner_map.get("cells_ne") or []
    ]
    entity = SceneEntity(
        timestamp=_timestamp(stamp), frame_id=MAP_FRAME, id=f"{vehicle_id}/map", cubes=cubes
    )
    return [(topic(vehicle_id, keys.MAP), SceneUpdate(entities=[entity]))]


def event_message(vehicle_id: str, event: dict[str, Any], stamp: float) -> Topics:
    level = _FAILSAFE_LEVELS.get(str(event.get("kind")), LogLevel.Info)
    msg = Log(
        timestamp=_timestamp(stamp),
        level=level,
        message=str(event.get("text", "")),
        name=f"{vehicle_id}/{event.get('kind', '')}",
    )
    return [(topic(vehicle_id, keys.EVENTS), msg)]


FloatArray = npt.NDArray[np.float64]


def world_message(
    stamp: float,
    seg_a: FloatArray,
    seg_b: FloatArray,
    centres: FloatArray,
    radii: FloatArray,
) -> Topics:
    """A world's obstacles at one instant ([north, east] segments and circles): walls
    and polygon edges as lines, circles as cylinders."""
    ts = _timestamp(stamp)
    lines = []
    if len(seg_a):
        points = []
        for a, b in zip(seg_a, seg_b, strict=True):
            points += [enu(a[0], a[1]), enu(b[0], b[1])]
        lines.append(
            LinePrimitive(
                type=LinePrimitiveLineType.LineList,
                thickness=0.08,
                points=points,
                color=OBSTACLE_COLOR,
            )
        )
    cylinders = [
        CylinderPrimitive(
            pose=Pose(position=Vector3(x=float(c[1]), y=float(c[0]), z=_OBSTACLE_HEIGHT_M / 2)),
            size=Vector3(x=2 * float(r), y=2 * float(r), z=_OBSTACLE_HEIGHT_M),
            bottom_scale=1.0,
            top_scale=1.0,
            color=OBSTACLE_COLOR,
        )
        for c, r in zip(centres, radii, strict=True)
    ]
    entity = SceneEntity(
        timestamp=ts, frame_id=MAP_FRAME, id="world", lines=lines, cylinders=cylinders
    )
    return [(WORLD_TOPIC, SceneUpdate(entities=[entity]))]
