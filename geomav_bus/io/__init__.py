"""The bus's I/O, above its pure part: Zenoh sessions (zenoh_bus) and how they find each other
(topology), access control and signatures (security), what agents tell a live view (telemetry),
loss below Zenoh (relay: UDP relays; netns: namespaces and their forwarder), MCAP recordings
(recording, merge), and the leftovers of gone processes (pids)."""
