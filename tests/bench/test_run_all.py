"""bench.run_all: a benchmark's printed report becomes its section of RESULTS.md, replacing the last."""

import datetime

from bench import write_results_section
from bench.run_all import BENCHES, SELF_WRITING, markers, section


def test_a_benchmarks_output_replaces_its_own_section_only(tmp_path):
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n\n<!-- ==== other ==== -->\nkept\n<!-- ==== end other ==== -->\n")
    when = datetime.datetime(2026, 12, 24, 18, 0, tzinfo=datetime.timezone.utc)
    write_results_section(*markers("bench_rig"), section("bench_rig", "old figures\n", 31.0, when), results)
    write_results_section(*markers("bench_rig"), section("bench_rig", "new figures\n", 30.2, when), results)
    text = results.read_text()
    assert text.count("<!-- ==== bench_rig ==== -->") == 1 and "old figures" not in text
    assert "new figures" in text and "kept" in text
    # headed by the benchmark's own docstring, with its command, date and wall time
    assert "## Benchmark of the rig's profile streaming loop" in text
    assert "`python -m bench.bench_rig` with its defaults, 2026-12-24 18:00 UTC" in text and "30 s" in text


def test_every_benchmark_is_run_and_the_self_writing_ones_are_among_them():
    import pathlib
    here = pathlib.Path(__file__).parents[2] / "bench"
    on_disk = {p.stem for p in here.glob("bench_*.py")}
    assert on_disk == set(BENCHES)
    assert set(SELF_WRITING) <= set(BENCHES)
