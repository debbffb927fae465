"""The Foxglove layout for lmswarm recordings (``docs/foxglove-layout.json``): the map (a 3D
panel seen from above: area, emitter, routes, poses, plans, estimates with their ellipses,
fields of view, particle clouds coloured by weight), the metrics plots (RMSE with sqrt(CRB),
entropy) and the log, built with the Foxglove SDK's layout types."""

from __future__ import annotations

from typing import Any


def foxglove_layout(n: int = 4, area: float = 1000.0) -> str:
    """The layout JSON for recordings of ``n`` agents in [-area, area]^2."""
    import foxglove.layouts as fl

    topics: dict[str, Any] = {
        t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        for t in ("/scene/area", "/scene/emitter", "/scene/routes")
    }
    for i in range(n):
        topics[f"/agents/{i}/pose"] = fl.BaseRendererPoseTopicSettings(visible=True)
        topics[f"/agents/{i}/plan"] = fl.BaseRendererPosesTopicSettings(visible=True)
        for c in ("estimate", "fov"):
            topics[f"/agents/{i}/{c}"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        topics[f"/agents/{i}/particles"] = fl.BaseRendererPointCloudTopicSettings(
            visible=True,
            point_size=3.0,
            color_mode="colormap",
            color_field="weight",
            color_map="turbo",
        )
    map_panel = fl.ThreeDeePanel(
        title="map",
        config=fl.ThreeDeeConfig(
            follow_tf="scene",
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=3.2 * area, phi=0.0, target=(0.0, 0.0, 0.0)
            ),
            topics=topics,
        ),
    )

    def plot(title: str, *series: tuple[str, str]) -> Any:
        return fl.PlotPanel(
            title=title,
            config=fl.PlotConfig(
                paths=[fl.PlotSeries(value=v, label=label, enabled=True) for v, label in series],
                show_legend=True,
                x_axis_val="timestamp",
            ),
        )

    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                content=plot("error", ("/metrics.rmse", "RMSE"), ("/metrics.crb_sqrt", "sqrt(CRB)"))
            ),
            fl.SplitItem(content=plot("entropy (nat)", ("/metrics.entropy", "mean entropy"))),
            fl.SplitItem(content=fl.LogPanel(title="log", config=fl.LogConfig())),
        ],
    )
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=2, content=map_panel), fl.SplitItem(content=plots)],
        )
    )
    return layout.to_json()


if __name__ == "__main__":  # python -m lmswarm.viz.layout > docs/foxglove-layout.json
    import json

    print(json.dumps(json.loads(foxglove_layout()), indent=1))
