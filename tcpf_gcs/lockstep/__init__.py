"""The lockstep harness: the whole fleet in one process, one simulated clock, no sockets.

See :mod:`tcpf_gcs.lockstep.harness`; :mod:`tcpf_gcs.lockstep.direct_link` is the
agents' link to their in-process vehicles.
"""

from tcpf_gcs.lockstep.harness import *  # noqa: F403
from tcpf_gcs.lockstep.harness import __all__ as __all__
