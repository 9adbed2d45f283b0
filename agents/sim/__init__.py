"""In-process simulation: the agents' own core in logical time, and what-if replays of recordings."""
