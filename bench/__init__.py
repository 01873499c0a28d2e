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


def _whole(least: int):
    import argparse

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of at least {least}") from None
        if v < least:
            raise argparse.ArgumentTypeError(f"{v}: expected a whole number of at least {least}")
        return v
    return parse


def _scenario_name(text: str) -> str:
    import argparse

    from planner.scenario import scenarios_dir
    names = sorted(p.stem for p in scenarios_dir().glob("*.toml"))
    if text not in names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected one of {', '.join(names)}")
    return text


def sweep_parser(doc: str, *, phases: int = 8, n: int = 100):
    """The arguments of the benchmarks that sweep one scenario's deck phases: --scenario (a name in
    scenarios/), --phases (at least 1) and --n (the plan's segments, at least 10). A bad value is
    argparse's one line and exit 2. The caller adds its own arguments and parses."""
    import argparse
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--scenario", type=_scenario_name, default="lab-deck", help="a scenario's name in scenarios/")
    ap.add_argument("--phases", type=_whole(1), default=phases, help="deck phases swept, 0.5 s apart")
    ap.add_argument("--n", type=_whole(10), default=n, help="the plan's segments")
    return ap
