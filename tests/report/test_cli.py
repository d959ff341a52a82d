"""``tcpf-gcs report``: exit status, output, and clear messages for broken run directories."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from tcpf_gcs.cli import main


@pytest.fixture
def run_copy(paper_run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(paper_run, dst, ignore=shutil.ignore_patterns("report"))
    return dst


def test_report_prints_the_summary_and_where_it_is(
    run_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", str(run_copy), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "arrival spread" in out and "min separation flown" in out
    assert str(run_copy / "report") in out
    assert (run_copy / "report" / "summary.json").is_file()
    assert "Arrival (γ = t_f = 19.86 s)" in (run_copy / "report" / "summary.txt").read_text()


def test_json_output_is_the_summary_file(
    run_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_dir = tmp_path / "elsewhere"
    assert main(["report", str(run_copy), "-o", str(out_dir), "--no-figures", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out_dir / "summary.json").read_text())
    assert printed["format"] == "tcpf-report-summary/1" and printed["run"]["kind"] == "lockstep"


def test_d_safe_from_the_command_line(run_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(run_copy), "--no-figures", "--json", "--d-safe", "10.5"]) == 0
    sep = json.loads(capsys.readouterr().out)["separation"]
    assert sep["d_safe_m"] == 10.5 and sep["d_safe_source"] == "the command line"
    assert sep["flown_below_d_safe"] is True  # the paper's plan keeps 10.1 m
    assert sep["flown_margin_to_d_safe_m"] == pytest.approx(sep["flown_min_m"] - 10.5)


def _drop_flight(run: Path) -> None:
    (run / "vehicles" / "3" / "flight.csv").unlink()


def _garble_summary(run: Path) -> None:
    (run / "vehicles" / "2" / "summary.json").write_text('{"vehicle_id": 2, "links": {')


def _unknown_vehicle_in_run_json(run: Path) -> None:
    doc = json.loads((run / "run.json").read_text())
    doc["vehicles"].append(9)
    (run / "run.json").write_text(json.dumps(doc))


def _unknown_vehicle_dir(run: Path) -> None:
    shutil.copytree(run / "vehicles" / "1", run / "vehicles" / "7")


def _unknown_link_sender(run: Path) -> None:
    p = run / "vehicles" / "1" / "summary.json"
    doc = json.loads(p.read_text())
    doc["links"]["12"] = doc["links"]["3"]
    p.write_text(json.dumps(doc))


def _wrong_vehicle_id(run: Path) -> None:
    p = run / "vehicles" / "4" / "summary.json"
    doc = json.loads(p.read_text())
    doc["vehicle_id"] = 5
    p.write_text(json.dumps(doc))


def _garble_csv_cell(run: Path) -> None:
    p = run / "vehicles" / "5" / "flight.csv"
    lines = p.read_text().splitlines(keepends=True)
    cells = lines[300].split(",")
    cells[6] = "gamma?"  # the gamma column
    lines[300] = ",".join(cells)
    p.write_text("".join(lines))


def _drop_csv_column(run: Path) -> None:
    p = run / "vehicles" / "1" / "flight.csv"
    lines = p.read_text().splitlines(keepends=True)
    lines[0] = lines[0].replace("e_pf_m,", "e_pf_norm,")
    p.write_text("".join(lines))


def _short_row_mid_file(run: Path) -> None:
    p = run / "vehicles" / "2" / "flight.csv"
    lines = p.read_text().splitlines(keepends=True)
    lines[100] = "1.0,2.0\n"
    p.write_text("".join(lines))


def _garble_scenario(run: Path) -> None:
    p = run / "scenario.toml"
    p.write_text(p.read_text().replace("t_f_s = 19.86", "t_f_s = -1"))


def _drop_run_json(run: Path) -> None:
    (run / "run.json").unlink()


def _bad_kind(run: Path) -> None:
    doc = json.loads((run / "run.json").read_text())
    doc["kind"] = "hil"
    (run / "run.json").write_text(json.dumps(doc))


BROKEN: dict[str, tuple[Callable[[Path], None], str, tuple[str, ...]]] = {
    "missing flight.csv": (_drop_flight, "vehicles/3/flight.csv", ("missing",)),
    "garbled summary.json": (_garble_summary, "vehicles/2/summary.json", ("not valid JSON",)),
    "unknown vehicle in run.json": (_unknown_vehicle_in_run_json, "run.json", ("unknown", "9")),
    "unknown vehicle directory": (_unknown_vehicle_dir, "vehicles/7", ("unknown vehicle",)),
    "unknown link sender": (_unknown_link_sender, "vehicles/1/summary.json", ("links.12",)),
    "record of another vehicle": (_wrong_vehicle_id, "vehicles/4/summary.json", ("vehicle_id",)),
    "non-number in flight.csv": (_garble_csv_cell, "vehicles/5/flight.csv", ("line 301", "gamma")),
    "missing column": (_drop_csv_column, "vehicles/1/flight.csv", ("missing columns", "e_pf_m")),
    "short row": (_short_row_mid_file, "vehicles/2/flight.csv", ("line 101", "2 fields")),
    "invalid scenario": (_garble_scenario, "scenario.toml", ("t_f_s",)),
    "missing run.json": (_drop_run_json, "run.json", ("missing",)),
    "unknown kind": (_bad_kind, "run.json", ("kind", "hil")),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_run_dir_is_bad_input(
    case: str, run_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    breaker, file, words = BROKEN[case]
    breaker(run_copy)
    assert main(["report", str(run_copy), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "tcpf-gcs report: error:" in err
    assert str(run_copy / file) in err, err
    for w in words:
        assert w in err, err
    assert not (run_copy / "report").exists()


def test_truncated_last_row_is_a_warning(
    run_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A process killed mid-write leaves half a row: the report is still built, and says so."""
    p = run_copy / "vehicles" / "1" / "flight.csv"
    text = p.read_text()
    p.write_text(text[: len(text) - 200])
    assert main(["report", str(run_copy), "--no-figures", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert any("truncated" in w and "flight.csv" in w for w in doc["warnings"])


def test_not_a_run_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_compare_needs_two_runs_and_an_output(
    run_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", str(run_copy), "--compare", "-o", "x"]) == 2
    assert "exactly two" in capsys.readouterr().err
    assert main(["report", str(run_copy), str(run_copy), "--compare"]) == 2
    assert "-o OUT_DIR" in capsys.readouterr().err
    assert main(["report", str(run_copy), str(run_copy)]) == 2
    assert "--compare" in capsys.readouterr().err
