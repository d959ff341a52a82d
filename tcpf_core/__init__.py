"""The core of tcpf: what the simulator, the agent and the ground station share."""
