"""Campaigns: many simulated landings over varied conditions (spec, case, summary: pure; engine: Dask)."""
