"""The campaign's edge: cases as Dask tasks, results appended as they come, the summary written.

The engine is Dask's: an embedded ``distributed.LocalCluster`` of worker processes (one thread
each: a case is CPU-bound Python and IPOPT) or, with ``scheduler``, a running cluster (``dask
scheduler`` / ``dask worker``, dask-jobqueue). Each case is one task; the client writes one JSON
line per finished case to ``OUT/results.jsonl`` and flushes it, so a campaign stopped at any
moment keeps every case that finished, and a resumed one skips them. A task whose worker dies is
rescheduled by the scheduler (up to ``distributed.scheduler.allowed-failures`` times, default 3);
one that raises is retried ``retries`` times; after that the case is recorded with outcome
``error`` (the exception in one line) and the campaign goes on. At the end of every run (a resumed
one, and one with nothing left to run, too) summary.json, results.parquet, results.csv, the plots
and report.html are written from results.jsonl (campaign.report).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from campaign.case import run_case
from campaign.spec import CampaignSpec, CaseSpec, case_spec
from campaign.summary import summarize

RESULTS = "results.jsonl"
SUMMARY = "summary.json"
META = "campaign.json"


class CampaignRunError(RuntimeError):
    """A campaign that cannot start or go on (a bad --out, an unreachable scheduler); one line."""


@dataclass(frozen=True)
class CampaignRun:
    summary: dict
    ran: int
    out_dir: Path


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def read_results(path: Path) -> list[dict]:
    """The rows of a results.jsonl; a last line cut short by a kill is left out."""
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def case_record(out_dir: Path, index: int) -> dict:
    """Case ``index``'s record in a campaign folder (its last line in results.jsonl: the row and, when it
    flew, its trajectory); a CampaignRunError (one line) when the folder or the case is not there."""
    out_dir = Path(out_dir)
    path = out_dir / RESULTS
    if not path.is_file():
        raise CampaignRunError(f"{out_dir}: has no {RESULTS}; expected a campaign's --out folder")
    rows = read_results(path)
    found = [r for r in rows if r.get("case") == index]
    if not found:
        cases = sorted({r["case"] for r in rows if isinstance(r.get("case"), int)})
        have = f"cases {cases[0]}..{cases[-1]} ({len(cases)} recorded)" if cases else "no case recorded"
        raise CampaignRunError(f"--case {index}: not in {path} ({have}); expected a recorded case")
    return found[-1]


def _error_row(case: CaseSpec, exc: BaseException) -> dict:
    from dataclasses import asdict
    i = case.inputs
    text = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    return {"case": i.index, "outcome": "error", "reason": type(exc).__name__, "detail": text,
            **{k: v for k, v in asdict(i).items() if k != "index"}}


def _prepare_out(spec: CampaignSpec, out_dir: Path, resume: bool) -> set[int]:
    if out_dir.exists() and not out_dir.is_dir():
        raise CampaignRunError(f"--out {out_dir}: is a file, expected a folder for results.jsonl and summary.json")
    results = out_dir / RESULTS
    meta = out_dir / META
    if resume:
        if meta.exists():
            old = json.loads(meta.read_text()).get("fingerprint")
            if old != spec.fingerprint:
                raise CampaignRunError(f"--resume {out_dir}: its results are of another spec (fingerprint {old}, "
                                       f"this spec's {spec.fingerprint}); expected the spec it was started with")
        done = {r["case"] for r in read_results(results)}
    else:
        if results.exists() and results.stat().st_size > 0:
            raise CampaignRunError(f"--out {out_dir}: has results.jsonl already; expected --resume, or another --out")
        done = set()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps({"campaign": spec.name, "source": spec.source, "seed": spec.seed,
                                    "fingerprint": spec.fingerprint}, indent=2) + "\n")
    except OSError as exc:
        raise CampaignRunError(f"--out {out_dir}: cannot write ({exc.strerror or exc})") from None
    return done


def _client(workers: int | None, scheduler: str | None):
    from distributed import Client, LocalCluster
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignRunError(f"--scheduler {scheduler}: cannot connect ({str(exc).splitlines()[0]})") from None
    n = workers or os.cpu_count() or 1
    # one thread per worker process: a case is CPU-bound (Python and IPOPT); BLAS single-threaded too
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=50,
                           env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
    return Client(cluster), cluster


def _task(case: CaseSpec) -> dict:
    return run_case(case).record()


def run_campaign(spec: CampaignSpec, out_dir: Path, *, count: int | None = None, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False, retries: int = 2,
                 task: Callable[[CaseSpec], dict] = _task, on_row: Callable[[dict, int, int], None] | None = None,
                 on_start: Callable[[int], None] | None = None, spot_checks: int = 0,
                 on_spot_check: Callable[[dict, int, int], None] | None = None) -> CampaignRun:
    """Run the cases of ``spec`` not yet in ``out_dir`` (``count`` overrides the spec's); ``on_start(total)``
    is told how many once they are submitted, each row is written as it comes and ``on_row(row,
    finished, total)`` told. ``task`` is what a worker runs on a case (a test replaces it).
    ``spot_checks``: then cases 0..K-1 also as full dry runs (campaign.spot_check; those not yet in
    spot_checks.jsonl), here, one after another, ``on_spot_check(record, finished, total)`` told."""
    from distributed import as_completed

    from campaign.report import write_outputs

    out_dir = Path(out_dir)
    n = spec.count if count is None else count
    done = _prepare_out(spec, out_dir, resume)
    todo = [i for i in range(n) if i not in done]
    ran = 0
    if todo:
        client, cluster = _client(workers, scheduler)
        try:
            cases = [case_spec(spec, i) for i in todo]
            futures = client.map(task, cases, key=[f"case-{spec.fingerprint}-{i}" for i in todo],
                                 retries=retries, pure=False)
            by_key = {f.key: c for f, c in zip(futures, cases)}
            if on_start is not None:
                on_start(len(todo))
            with open(out_dir / RESULTS, "a", encoding="utf-8") as fh:
                for fut in as_completed(futures):
                    try:
                        row = fut.result()
                    except Exception as exc:   # the case's own exception, or KilledWorker after the retries
                        row = _error_row(by_key[fut.key], exc)
                    fh.write(json.dumps({k: _json_safe(v) for k, v in row.items()}, allow_nan=False) + "\n")
                    fh.flush()
                    ran += 1
                    fut.release()
                    if on_row is not None:
                        on_row(row, ran, len(todo))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    spot_ran = 0
    if spot_checks > 0:
        from campaign.spot_check import run_spot_checks
        spot_ran = run_spot_checks([case_spec(spec, i) for i in range(min(spot_checks, n))], out_dir, on_spot_check)
    rows = [r for r in read_results(out_dir / RESULTS) if r["case"] < n]
    summary = summarize(rows, spec.name, ran)
    from campaign.spot_check import SPOT_CHECKS, read_spot_checks, spot_check_table
    summary["spot_checks_ran"] = spot_ran
    summary["spot_checks"] = spot_check_table([s for s in read_spot_checks(out_dir / SPOT_CHECKS) if s["case"] < n], rows)
    tmp = out_dir / (SUMMARY + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    tmp.replace(out_dir / SUMMARY)
    try:
        write_outputs(rows, summary, out_dir)
    except OSError as exc:
        raise CampaignRunError(f"--out {out_dir}: cannot write the tables, plots or report ({exc.strerror or exc})") from None
    return CampaignRun(summary, ran, out_dir)
