"""The wire: MAVLink framing, the simulator link codec (both ends), ports and ids."""
