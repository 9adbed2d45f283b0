"""The message bus: message Structs, key expressions, Zenoh sessions and MCAP recordings."""
