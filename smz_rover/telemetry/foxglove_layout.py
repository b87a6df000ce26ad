"""The Foxglove layout for smz-rover's channels (docs/foxglove-layout.json).

Built with the Foxglove SDK's typed layout API (``foxglove.layouts``), so a panel or
setting that Foxglove does not know fails here and not in the app:
``python -m smz_rover.telemetry.foxglove_layout [VEHICLE_ID] > docs/foxglove-layout.json``
(tests/telemetry/test_foxglove_layout.py checks the file is what this prints).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

import foxglove.layouts as fl

from smz_rover.telemetry import foxglove_map as fmap
from smz_rover.telemetry import keys


def layout(vehicle_id: str = "rover1") -> fl.Layout:
    """A 3D map following the rover (path, trail, ranges, SMZ scene, the planner's
    route and map, world) beside plots of speeds, wheels against +-w_max, clearance
    and the flags, and the log."""

    def t(leaf: str) -> str:
        return fmap.topic(vehicle_id, leaf)

    plot = t("telemetry/plot")
    scene = fl.ThreeDeePanel(
        title=f"{vehicle_id}: map (x east, y north)",
        config=fl.ThreeDeeConfig(
            fixed_frame=fmap.MAP_FRAME,
            follow_tf=vehicle_id,
            follow_mode="follow-position",
            topics={
                t("telemetry/pose"): fl.BaseRendererPoseTopicSettings(visible=True),
                t("telemetry/trail"): fl.BaseRendererPosesTopicSettings(visible=True),
                t(keys.RANGES): fl.BaseRendererPointCloudTopicSettings(
                    visible=True, point_size=4.0, decay_time=0.0
                ),
                t("telemetry/smz"): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t(keys.PATH): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t(keys.PLAN): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t(keys.MAP): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                fmap.WORLD_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            },
        ),
    )

    def series(field: str, label: str) -> fl.PlotSeries:
        return fl.PlotSeries(value=f"{plot}.{field}", label=label)

    def plot_panel(title: str, paths: list[fl.PlotSeries]) -> fl.SplitItem:
        return fl.SplitItem(
            content=fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths, show_legend=True))
        )

    plots = fl.SplitContainer(
        direction="column",
        items=[
            plot_panel("u (m/s), r (rad/s)", [series("u", "u"), series("r", "r")]),
            plot_panel(
                "wheels (rad/s)",
                [
                    series("w_left", "w_left"),
                    series("w_right", "w_right"),
                    series("w_max", "w_max"),
                ],
            ),
            plot_panel(
                "clearance (m), r_S (m)",
                [series("clearance_m", "clearance"), series("r_s", "r_S")],
            ),
            plot_panel(
                "flags",
                [
                    series("avoiding", "avoiding"),
                    series("failsafe", "failsafe"),
                    series("engaged", "engaged"),
                    series("link_up", "link up"),
                ],
            ),
            fl.SplitItem(
                content=fl.LogPanel(
                    title="events", config=fl.LogConfig(topic_to_render=t(keys.EVENTS))
                )
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=scene),
                fl.SplitItem(proportion=2, content=plots),
            ],
        )
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    text = layout(args[0] if args else "rover1").to_json()
    print(json.dumps(json.loads(text), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
