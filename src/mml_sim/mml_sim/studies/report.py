"""The generated sections of a Markdown report (reproduce/report.md): each
study writes its own between a begin and an end marker, replacing the one
an earlier run wrote."""

from __future__ import annotations

from pathlib import Path


def insert_section(report: Path, section: str, begin: str, end: str) -> None:
    """Put the section into the report, replacing an earlier one."""
    text = report.read_text() if report.exists() else ""
    if begin in text and end in text:
        a = text.index(begin)
        b = text.index(end) + len(end)
        text = text[:a] + section + text[b:]
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    report.write_text(text)
