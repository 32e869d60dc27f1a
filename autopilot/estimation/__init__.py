"""State estimation: what the vehicle believes of itself, from its sensors (or, for A/B tests, the simulator's truth)."""
