"""Flight logs: record every run, read it back, review it.

* :mod:`flightlog.recorder`  -- ``Recorder``: MCAP (Foxglove schemas) + MAVLink .tlog + candump + summary.json,
  a bounded queue and one writer thread (the 100 Hz loop never waits on the disk).
* :mod:`flightlog.topics`    -- the topic contract: names, keys, units, JSON schemas.
* :mod:`flightlog.reader`    -- read a run folder back, recovering what it can from a truncated MCAP.
* :mod:`flightlog.series`    -- typed arrays of a run (pure).
* :mod:`flightlog.metrics`   -- the review metrics (pure).
* :mod:`flightlog.plots`     -- PNG plots and the self-contained HTML report.
* :mod:`flightlog.review`    -- ``review_run``: what ``land review`` calls.
* :mod:`flightlog.synthetic` -- synthetic runs with closed-form answers, through the real Recorder.
"""
