"""The Foxglove layout of a run's view (see geomav.present.live): the Map panel with the MAVs and the
world, a plot of the correct MAVs and the agreement per step, the latest decisions, the fates.

recordings/geomav.foxglove-layout.json in the repository is this layout as the Foxglove app imports
it (python -m geomav.present.layout writes it); the tests keep the two the same.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from geomav.bus.records import TOPIC_ROUND, TOPIC_WORLD
from geomav.present.live import TOPIC_FATES, TOPIC_LATEST, TOPIC_STEPS

ZOOM = 14  # a world of a few kilometres


def layout() -> fl.Layout:
    share = fl.PlotSecondaryAxis(id="share", label="agreement", min=0, max=1)
    plot = fl.PlotPanel(title="correct MAVs and agreement per step", config=fl.PlotConfig(
        x_axis_val="index", x_axis_label="step - 1", y_axis_label="correct MAVs", secondary_axes=[share],
        paths=[fl.PlotSeries(value=f"{TOPIC_STEPS}.steps[:].correct", label="correct MAVs"),
               fl.PlotSeries(value=f"{TOPIC_STEPS}.steps[:].agreement", label="agreement", y_axis_id="share")]))
    world = fl.MapPanel(title="MAVs and the world", config=fl.MapConfig(
        zoom_level=ZOOM, topic_colors={TOPIC_WORLD: "#2ca02c"}))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=plot),
        fl.SplitItem(proportion=2, content=fl.TablePanel(title="latest decisions",
                                                        config=fl.TableConfig(topic_path=f"{TOPIC_LATEST}.rows"))),
        fl.SplitItem(proportion=1, content=fl.TabContainer(tabs=[
            fl.TabItem(title="fates",
                       content=fl.RawMessagesPanel(config=fl.RawMessagesConfig(topic_path=TOPIC_FATES))),
            fl.TabItem(title="rounds",
                       content=fl.RawMessagesPanel(config=fl.RawMessagesConfig(topic_path=TOPIC_ROUND))),
        ])),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=world), fl.SplitItem(proportion=2, content=right)]))


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
