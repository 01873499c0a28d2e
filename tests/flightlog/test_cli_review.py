"""`land review` as a user runs it: the installed entry point in a subprocess."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import cli
from flightlog import topics as T

LAND = Path(sys.executable).with_name("land")
ROOT = Path(__file__).resolve().parents[2]


def land_review(*args: str):
    # Typer runs a lone command as the app itself; once other commands exist it is `land review`.
    prefix = ["review"] if len(cli.land_app.registered_commands) > 1 else []
    return subprocess.run([str(LAND), *prefix, *map(str, args)], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)


def test_json_holds_every_documented_key(flight):
    run_dir, truth = flight
    r = land_review(run_dir, "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    page = (ROOT / "docs" / "flightlog.md").read_text()
    section = page[page.index("<!-- ==== review keys ==== -->"):page.index("<!-- ==== end review keys ==== -->")]
    documented = set(re.findall(r"^\| `([a-z0-9_]+)` \|", section, flags=re.M))
    assert set(m) == documented                       # every key documented, every documented key present
    assert m["outcome"] == "landed" and m["deadline_misses"] == truth.late_setpoints + truth.skipped_setpoints
    assert r.stderr == ""


def test_table_and_plots(flight, tmp_path):
    run_dir, _ = flight
    out = tmp_path / "plots"
    r = land_review(run_dir, "--plot", out)
    assert r.returncode == 0, r.stderr
    assert "landed" in r.stdout and "deadline misses" in r.stdout
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["inputs.png", "landing.png", "loop_period.png", "replans.png", "tracking.png", "trajectory.png"]
    html = (out / "report.html").read_text()
    imgs = re.findall(r'<img [^>]*src="([^"]+)"', html)
    assert len(imgs) == len(pngs)
    for src in imgs:                                   # self-contained: every image inline, a real PNG
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing fetched from elsewhere: no script loaded from a source, no tag outside the scripts
    # pointing out of the file (plotly.js is inlined; its code holds addresses of optional parts,
    # such as map outlines, that a scatter plot never loads)
    assert not re.findall(r"<script[^>]*\bsrc\s*=", html)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", html, flags=re.S)
    assert not re.findall(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", markup)
    assert html.count("Plotly.newPlot") == 1 and "The landing (interactive" in html
    # in words and units, section by section; metric keys and nulls only in the JSON at the end
    from flightlog.review import REVIEW_SECTIONS
    words, raw = markup.split("<details><summary>All metrics", 1)
    assert [t for t, _ in REVIEW_SECTIONS if f"<h2>{t}</h2>" in words][:3] == ["Outcome", "Touchdown", "Tracking"]
    assert "<tr><th>touchdown position error</th><td class=v>" in words and "</td><td>m</td></tr>" in words
    assert "touchdown_position_error_m" not in words and "null" not in words and "None" not in words
    assert "touchdown_position_error_m" in raw
    assert len(re.findall(r"<figcaption>[A-Z][^<]+</figcaption>", html)) == len(pngs)


def test_rig_move_log_is_reviewed(rig_move, tmp_path):
    run_dir, truth = rig_move
    r = land_review(run_dir, "--json", "--plot", tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["run_kind"] == "rig" and m["rig_drive_faults"] == 1 and m["setpoint_rate_hz"] is None
    assert (tmp_path / "rig.png").is_file()


def test_truncated_log_is_reviewed_with_a_warning(flight, tmp_path):
    run_dir, _ = flight
    d = tmp_path / run_dir.name
    shutil.copytree(run_dir, d)
    data = (d / T.MCAP_FILE).read_bytes()
    (d / T.MCAP_FILE).write_bytes(data[: len(data) // 2])
    r = land_review(d, "--json")
    assert r.returncode == 0
    assert json.loads(r.stdout)["truncated"] is True
    assert re.search(r"^warning: run\.mcap is truncated", r.stderr, flags=re.M)


def test_plot_dir_that_is_a_file_one_line_exit_2(flight, tmp_path):
    f = tmp_path / "plots"
    f.write_text("not a folder")
    r = land_review(flight[0], "--plot", f)
    assert r.returncode == 2 and r.stderr.strip() == f"error: --plot {f}: is a file, expected a folder to write the plots into"


@pytest.mark.parametrize("case", ["missing", "file", "not a run", "empty run", "folder of runs"])
def test_bad_logdir_one_line_exit_2(case, tmp_path, flight):
    if case == "missing":
        target, expect = tmp_path / "nope", "no such folder"
    elif case == "file":
        target = tmp_path / "x.mcap"
        target.write_bytes(b"hello")
        expect = "is a file"
    elif case == "not a run":
        target, expect = tmp_path, "not a run folder"
        (tmp_path / "notes.txt").write_text("x")
    elif case == "empty run":
        target = tmp_path / "20260101-000000-empty"
        target.mkdir()
        (target / T.MCAP_FILE).write_bytes(b"")
        expect = "no messages recorded"
    else:
        target, expect = flight[0].parent, "a folder of 1 runs"
    r = land_review(target)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
