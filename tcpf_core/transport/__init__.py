"""The fleet network: the Zenoh wire format, the session, the fleet clock."""
