"""Benchmarks; each writes its current figures into bench/RESULTS.md between its own markers."""

from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


def write_results_section(begin: str, end: str, text: str, results: Path = RESULTS) -> None:
    """Put ``text`` (which starts with ``begin`` and ends with ``end``) in place of that section of
    RESULTS.md, or at its end when the section is not there yet: the file holds current figures."""
    old = results.read_text() if results.exists() else "# Benchmark results\n"
    if begin in old and end in old:
        new = old[:old.index(begin)] + text + old[old.index(end) + len(end):]
    else:
        new = old.rstrip() + "\n\n" + text + "\n"
    results.write_text(new)
