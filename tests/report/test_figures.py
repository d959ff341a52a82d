"""The figures are written from a real lockstep run; the topology panels are the schedule's."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from tcpf_core.scenario import Scenario, load_scenario
from tcpf_core.topology import Schedule
from tcpf_gcs.report import build_report
from tcpf_gcs.report.figures import FIGURE_NAMES, distinct_graphs


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def test_figures_are_written(paper_run: Path, tmp_path: Path) -> None:
    r = build_report(paper_run, tmp_path)
    assert tuple(r.figures) == FIGURE_NAMES
    for name, path in r.figures.items():
        assert path == tmp_path / f"{name}.png" and path.is_file()
        w, h = _png_size(path)
        assert 700 <= w <= 2500 and 350 <= h <= 2000, (name, w, h)
        assert path.stat().st_size > 20_000, name  # a plot, not an empty canvas
    assert {p.name for p in tmp_path.iterdir()} == {
        "summary.json",
        "summary.txt",
        *(f"{n}.png" for n in FIGURE_NAMES),
    }


def test_paper_topologies_are_d1_to_d3(paper: Scenario) -> None:
    graphs = distinct_graphs(paper.schedule)
    assert [c for _, c in graphs] == ["D1: 0.03 s", "D2: 0.03 s", "D3: 0.03 s"]
    assert graphs[0][0].edges == frozenset({(2, 1), (5, 4), (3, 5)})


def test_distinct_graphs_of_other_schedules() -> None:
    sc = load_scenario("scenarios/scale_20.toml")  # named graphs keep their names
    captions = [c for _, c in distinct_graphs(sc.schedule)]
    assert captions == ["C2: 0.03 s", "C5: 0.03 s", "C6: 0.03 s"]
    ring = Schedule.from_edge_lists(
        range(1, 21), [([((k + 1) % 20 + 1, k + 1)], "0.03") for k in range(20)]
    )
    graphs = distinct_graphs(ring)
    assert len(graphs) == 20 and graphs[0][1] == "D1: 0.03 s"  # inline edges get D<k>
    s = Schedule.from_edge_lists(
        (1, 2, 3),
        [([(2, 1)], "0.5"), ([(3, 2)], "0.25"), ([(2, 1)], "0.5")],
        periodic=False,
        tail=[(2, 1), (3, 2)],
    )
    captions = [c for _, c in distinct_graphs(s)]
    assert captions == ["D1: 0.5 s ×2", "D2: 0.25 s", "tail: after 1.25 s"]


@pytest.mark.parametrize("n", [3, 12, 25])
def test_vehicle_colours_are_distinct(n: int) -> None:
    from tcpf_gcs.report.figures import vehicle_colours

    colours = vehicle_colours(list(range(1, n + 1)))
    assert len(set(colours.values())) == n
