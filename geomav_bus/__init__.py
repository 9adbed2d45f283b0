"""The message bus, its pure part: the message and record Structs, the key expressions, the link
model and the medium, the nemesis's plan, and the Bus protocol an agent depends on. Nothing here
touches Zenoh, MCAP, a socket or a file (tests/test_layout.py holds it to that); the I/O is
geomav.bus.io, above it."""
