"""The world as GeoJSON, for Foxglove's Map panel: circles, decoy circles, waypoints, the true path."""

from __future__ import annotations

import json
import math

from geomav.worldgen import Circle, World
from geomav.worldgen.frame import to_geo

SEGMENTS = 72


def _ring(world: World, circle: Circle) -> list[list[float]]:
    points = []
    for i in range(SEGMENTS + 1):
        a = 2 * math.pi * i / SEGMENTS
        lat, lon = to_geo(world.origin, (circle.centre[0] + circle.radius * math.cos(a),
                                         circle.centre[1] + circle.radius * math.sin(a)))
        points.append([lon, lat])  # GeoJSON is longitude first
    return points


def world_geojson(world: World) -> str:
    features = []

    def add(geometry: dict, **props: object) -> None:
        features.append({"type": "Feature", "geometry": geometry, "properties": props})

    path = [list(reversed(to_geo(world.origin, p))) for p in world.waypoints]
    add({"type": "LineString", "coordinates": path}, name="true path", style={"color": "#2ca02c", "weight": 3})
    for i, p in enumerate(path):
        add({"type": "Point", "coordinates": p}, name=f"p_{i}")
    for step in world.steps:
        add({"type": "LineString", "coordinates": _ring(world, step.circle)}, name=f"S_{step.index}",
            style={"color": "#1f77b4"})
        if step.decoy_circle is not None:
            add({"type": "LineString", "coordinates": _ring(world, step.decoy_circle)}, name=f"S'_{step.index}",
                style={"color": "#d62728", "dashArray": "4 4"})
    return json.dumps({"type": "FeatureCollection", "features": features})
