"""The simulated vehicle as it was before the hot-path optimisation (2026-12-13), kept verbatim.

``dynamics``, ``controllers``, ``autopilot``, ``battery`` and ``vehicle`` are copies of the
``sim_vehicles`` modules of commit 839f985 with their imports of each other made relative;
``test_sim_equivalence.py`` flies the reference and the optimised :class:`SimVehicle` side by
side and requires the same flight to float rounding. Do not edit (except to follow a changed
import): the point is that this is the old arithmetic.
"""
