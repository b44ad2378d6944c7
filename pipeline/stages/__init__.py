"""Stage logic as plain objects with ``step(packet) -> list[Packet]``; pipeline.runner wraps
them in a Zenoh session loop, pipeline.inprocess calls them in one loop."""
