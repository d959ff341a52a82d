"""Documentation that is generated from the code must match it."""

from __future__ import annotations

from pathlib import Path

from tcpf_core.scenario import reference_markdown
from tcpf_gcs.cli.scenario import BEGIN, END


def test_scenario_key_reference_is_current() -> None:
    text = Path("docs/scenarios.md").read_text(encoding="utf-8")
    current = text[text.index(BEGIN) + len(BEGIN) : text.index(END)]
    assert current == reference_markdown(), (
        "docs/scenarios.md is stale: regenerate the key reference with "
        "`tcpf-gcs scenario keys --update docs/scenarios.md`"
    )


def test_readme_quick_start_has_the_two_commands() -> None:
    readme = Path("README.md").read_text(encoding="utf-8")
    assert "make demo" in readme and "make test" in readme
