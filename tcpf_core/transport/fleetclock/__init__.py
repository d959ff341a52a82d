"""The fleet clock: SITL on simulated time (``tcpf-fleet up --clock sim``).

:mod:`~tcpf_core.transport.fleetclock.protocol` (phases, acknowledgements, the delivery ledger),
:mod:`~tcpf_core.transport.fleetclock.authority` (``tcpf-fleet clock``: issues the phases),
:mod:`~tcpf_core.transport.fleetclock.participant` (what simulators, agents and ground stations
run).
``docs/architecture.md`` § Fleet clock says how the protocol makes a SITL fleet's flight the same
on a quiet and on a loaded machine.
"""
