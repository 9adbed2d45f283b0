"""The functional core: what a MAV senses, shares, decides and adopts. Pure functions, no I/O."""
