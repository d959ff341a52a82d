"""The integration suite: real SITL fleets on loopback (launch helpers from ``fleet_helpers``)."""

from __future__ import annotations

from fleet_helpers import assert_all_down, launch

__all__ = ["assert_all_down", "launch"]
