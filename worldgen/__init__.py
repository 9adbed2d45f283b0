"""The world a swarm flies through: waypoints, circles, places and their look-alike decoys."""

from geomav.worldgen.generate import CONDITIONS, LAYOUTS, default_indicators, generate
from geomav.worldgen.model import (
    Circle,
    Clues,
    Indicator,
    Place,
    Step,
    Vec,
    World,
    WorldError,
    load_world,
    save_world,
)

__all__ = [
    "Circle", "Clues", "Indicator", "Place", "Step", "Vec", "World", "WorldError",
    "CONDITIONS", "LAYOUTS", "default_indicators", "generate", "load_world", "save_world",
]
