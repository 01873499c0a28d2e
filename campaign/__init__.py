"""Campaigns: many simulated landings over varied conditions (spec, case, summary, results: pure; engine: Dask; report: files)."""
