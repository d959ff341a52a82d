"""docs/sim_vehicles.md agrees with the code it documents."""

from __future__ import annotations

from pathlib import Path

from sim_vehicles.mavlink_endpoint import GCS_LINK_RATES_HZ, ONBOARD_LINK_RATES_HZ
from sim_vehicles.parameters import (
    PARAMETER_TABLE_BEGIN,
    PARAMETER_TABLE_END,
    parameter_reference_markdown,
)
from sim_vehicles.px4 import FlightMode

DOC = Path("docs/sim_vehicles.md").read_text(encoding="utf-8")


def test_parameter_table_is_generated_from_the_code() -> None:
    i = DOC.index(PARAMETER_TABLE_BEGIN) + len(PARAMETER_TABLE_BEGIN)
    table = DOC[i : DOC.index(PARAMETER_TABLE_END)]
    assert table.strip() == parameter_reference_markdown().strip(), (
        "regenerate the table with sim_vehicles.parameters.parameter_reference_markdown()"
    )


def test_stream_table_matches_the_default_rates() -> None:
    rows = {}
    for line in DOC.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] in ONBOARD_LINK_RATES_HZ:
            rows[cells[0]] = cells
    assert set(rows) == set(ONBOARD_LINK_RATES_HZ)
    for name, (_, onboard, gcs, _) in rows.items():
        assert float(onboard.split()[0]) == ONBOARD_LINK_RATES_HZ[name], name
        want = GCS_LINK_RATES_HZ.get(name)
        assert (gcs == "–") if want is None else float(gcs) == want, name


def test_mode_table_has_the_custom_mode_words() -> None:
    for mode in FlightMode:
        assert f"| {int(mode)} |" in DOC, mode
