"""The vehicle's MAVLink face: ground-station links, the simulator link, telemetry and the protocols."""
