"""Sections of a document that a benchmark writes: the text between a begin and an end marker.

Every benchmark that updates ``docs/*.md`` (``--write``) replaces only its own marked section and
keeps the rest of the file as it is; the full report (``python -m tools.bench``) keeps them all.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence


def _span(text: str, begin: str, end: str) -> tuple[int, int] | None:
    """Where ``begin`` starts and the first ``end`` after it starts (None: no such section)."""
    start = text.find(begin)
    stop = text.find(end, start + len(begin)) if start >= 0 else -1
    return (start, stop) if stop >= 0 else None


def marked(text: str, begin: str, end: str) -> str | None:
    """The text between ``begin`` and the first ``end`` after it (None: no such section)."""
    span = _span(text, begin, end)
    return None if span is None else text[span[0] + len(begin) : span[1]]


def replace_marked(text: str, begin: str, end: str, body: str, heading: str = "") -> str:
    """``text`` with the section between ``begin`` and ``end`` replaced by ``body`` (its trailing
    whitespace trimmed); without such a section, it is appended (after ``heading``, if given)."""
    block = f"{begin}\n{body.rstrip()}\n{end}"
    span = _span(text, begin, end)
    if span is not None:
        return text[: span[0]] + block + text[span[1] + len(end) :]
    lead = f"\n\n{heading.rstrip()}\n\n" if heading else "\n\n"
    return text.rstrip() + lead + block + "\n"


def shown_command(module: str, argv: Sequence[str]) -> str:
    """``python -m module argv…`` as a section shows the command that wrote it: without ``--doc PATH``
    (a scratch file in the tests, noise in the document)."""
    shown: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
        elif a == "--doc":
            skip = True
        elif not a.startswith("--doc="):
            shown.append(a)
    return shlex.join(["python", "-m", module, *shown])
