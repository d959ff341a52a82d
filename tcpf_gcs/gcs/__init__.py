"""The ground station: fleet view, mission sequencing, CLI commands (over Zenoh only)."""
