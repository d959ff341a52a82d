"""tcpf_gcs: coordination agents, theory tools, trajectory planning and the GCS of tcpf.

Time-coordinated path following (TCPF) of quadrotor fleets over MAVLink and Zenoh, after
Kang, Kaminer, Cichella and Hovakimyan, "Coordinated Path Following of UAVs over Time-Varying
Digraphs Connected in an Integral Sense". See ``docs/architecture.md`` for the map of the code.
"""

__version__ = "0.1.0"
