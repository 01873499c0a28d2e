"""bench.sweep_parser: the phase-sweeping benchmarks' shared arguments, bad values refused in one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench import sweep_parser


def test_defaults_and_values_parse():
    a = sweep_parser("doc line\nmore", phases=4).parse_args([])
    assert (a.scenario, a.phases, a.n) == ("lab-deck", 4, 100)
    a = sweep_parser("doc").parse_args(["--scenario", "paper-fig6", "--phases", "3", "--n", "25"])
    assert (a.scenario, a.phases, a.n) == ("paper-fig6", 3, 25)


@pytest.mark.parametrize("args, what", [
    (["--phases", "0"], "--phases: 0: expected a whole number of at least 1"),
    (["--phases", "two"], "--phases: 'two': expected a whole number of at least 1"),
    (["--n", "5"], "--n: 5: expected a whole number of at least 10"),
    (["--scenario", "nowhere"], "--scenario: 'nowhere': expected one of lab-deck, "),
])
def test_a_bad_value_is_one_line_and_exit_2(args, what):
    # the benchmark's own command line, as a user types it
    r = subprocess.run([sys.executable, "-m", "bench.bench_ordering", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert what in last and "Traceback" not in r.stderr
