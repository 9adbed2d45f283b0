"""The process shell: one MAV as one OS process on Zenoh, the spawner of a swarm, republishing."""
