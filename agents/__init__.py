"""MAV agents: the functional core (recognition, geometry, algorithms, voting) and the shell around it."""

__version__ = "0.2.0"
