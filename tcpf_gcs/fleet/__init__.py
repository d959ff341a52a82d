"""The SITL fleet launcher (``tcpf-fleet``) and process supervision."""
