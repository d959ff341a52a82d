"""The generated ``[[trajectories]]`` block of a scenario file: render it, put it in place.

``tcpf-gcs plan`` writes its trajectories between two marker lines::

    # >>> tcpf-gcs plan: generated trajectories, do not edit by hand >>>
    ...
    # <<< tcpf-gcs plan <<<

:func:`replace_block` appends the block at the end of a scenario text when it is absent and
replaces it in place when present; every byte outside the block is preserved. These functions
are pure (text in, text out); the command line does the file I/O.
"""

from __future__ import annotations

from tcpf_core.trajectories.planner import Plan

__all__ = ["BEGIN_MARKER", "END_MARKER", "BlockError", "render_block", "replace_block"]

BEGIN_MARKER = "# >>> tcpf-gcs plan: generated trajectories, do not edit by hand >>>"
"""First line of the generated block."""
END_MARKER = "# <<< tcpf-gcs plan <<<"
"""Last line of the generated block."""


class BlockError(ValueError):
    """The scenario text has malformed markers (one without the other, or several blocks)."""


def _num(x: float) -> str:
    """Shortest round-trip decimal of a float, valid TOML."""
    text = repr(float(x))
    if text in ("nan", "inf", "-inf"):  # pragma: no cover - curves are finite by construction
        raise ValueError(f"cannot write {text} into a scenario")
    return text


def render_block(plan: Plan, spec_name: str, newline: str = "\n") -> str:
    """The marker-delimited block for ``plan``, ending with a newline.

    Control points are written with ``repr`` (shortest round-trip decimal), so the scenario
    reads back exactly the curves that were certified. A comment records the spec file name
    (``spec_name``, as given) and the certified bounds; nothing time- or host-dependent is
    written, so the same spec always gives the same block.
    """
    spec = plan.spec
    cert = plan.certificate
    worst_pair = min(cert.pairs, key=lambda p: p.lower_m) if cert.pairs else None
    v_max = max(v.speed.upper for v in cert.vehicles)
    a_max = max(v.acceleration.upper for v in cert.vehicles)
    cost = "∫‖p̈‖² dt" if spec.objective == "acceleration" else "∫‖d³p/dt³‖² dt"
    lines = [
        BEGIN_MARKER,
        f"# Planned by `tcpf-gcs plan {spec_name}`: {len(plan.vehicles)} Bézier "
        f"curve{'s' * (len(plan.vehicles) != 1)} of degree "
        f"{spec.degree} on [0, {spec.t_f_s:g}] s",
        f"# minimising {cost}, with d_safe = {spec.d_safe_m:g} m, v_max = {spec.v_max_m_s:g} m/s, "
        f"a_max = {spec.a_max_m_s2:g} m/s².",
        f"# Certified (Bernstein bounds): max speed ≤ {v_max:.3f} m/s, "
        f"max acceleration ≤ {a_max:.3f} m/s²",
    ]
    if worst_pair is not None:
        assert worst_pair.vehicles is not None
        i, j = worst_pair.vehicles
        lines.append(f"# and min separation ≥ {worst_pair.lower_m:.3f} m (vehicles {i} and {j}).")
    for what, name, certs in (
        ("climb", "v_up_max", [v.climb for v in cert.vehicles if v.climb is not None]),
        ("descent", "v_down_max", [v.descent for v in cert.vehicles if v.descent is not None]),
    ):
        if certs:
            lines.append(
                f"# Certified {what} speed ≤ {max(c.upper for c in certs):.3f} m/s "
                f"({name} = {certs[0].limit:g} m/s)."
            )
    for v in plan.vehicles:
        lines += ["", "[[trajectories]]", f"vehicle = {v.vehicle_id}", 'kind = "bezier"']
        lines.append("control_points_enu_m = [")
        for p in v.curve.control_points:
            lines.append(f"    [{_num(p[0])}, {_num(p[1])}, {_num(p[2])}],")
        lines.append("]")
    lines.append(END_MARKER)
    return newline.join(lines) + newline


def _line_spans(text: str) -> list[tuple[int, int, str]]:
    """(start, end_including_newline, content_without_newline) of every line."""
    spans = []
    pos = 0
    for line in text.splitlines(keepends=True):
        content = line.rstrip("\r\n")
        spans.append((pos, pos + len(line), content))
        pos += len(line)
    return spans


def replace_block(text: str, block: str) -> str:
    """``text`` with its generated block replaced by ``block`` (appended if absent).

    Raises
    ------
    BlockError
        If the markers are unbalanced, out of order or appear more than once.
    """
    spans = _line_spans(text)
    begins = [k for k, (_, _, c) in enumerate(spans) if c.strip() == BEGIN_MARKER]
    ends = [k for k, (_, _, c) in enumerate(spans) if c.strip() == END_MARKER]
    if not begins and not ends:
        if not text:
            return block
        newline = "\r\n" if text.endswith("\r\n") else "\n"
        sep = "" if text.endswith("\n") else newline
        return text + sep + newline + block
    if len(begins) != 1 or len(ends) != 1 or ends[0] < begins[0]:
        raise BlockError(
            f"expected one generated block (a line {BEGIN_MARKER!r} followed by a line "
            f"{END_MARKER!r}); found {len(begins)} begin and {len(ends)} end markers"
            + (" in the wrong order" if begins and ends and ends[0] < begins[0] else "")
        )
    start = spans[begins[0]][0]
    end_line = spans[ends[0]]
    end = end_line[1]
    tail = text[end:]
    if end == len(text) and not text.endswith(("\n", "\r")):
        # the old block was the last line without a newline: keep it that way
        return text[:start] + block.rstrip("\r\n") + tail
    return text[:start] + block + tail
