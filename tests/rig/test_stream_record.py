"""rig.stream's record file: what the rig process hands the flight reads back field for field."""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from rig.stream import StreamResult, load_result, save_result


def test_a_stream_record_reads_back_field_for_field(tmp_path):
    rng = np.random.default_rng(7)
    s = 257
    r = StreamResult(np.arange(s, dtype=np.int64) * 10_000_000, np.arange(s, dtype=np.int64) * 10_000_000 + 123,
                     np.arange(s) + 0.25, rng.normal(size=(s, 3)), rng.integers(-9, 9, (s, 3)).astype(float),
                     np.where(rng.random((s, 3)) < 0.1, np.nan, rng.normal(size=(s, 3))),
                     rng.integers(0, 2**62, (s, 3)), 0.01, False, "heave (node 1): EMCY 0x8611", slipped_periods=3,
                     lag_periods=0.5, catch_up=0.2, leveled_s=None)
    save_result(tmp_path / "r.npz", r)
    back = load_result(tmp_path / "r.npz")
    for f in fields(StreamResult):
        a, b = getattr(r, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), f.name
        else:
            assert a == b and type(a) is type(b), (f.name, a, b)
