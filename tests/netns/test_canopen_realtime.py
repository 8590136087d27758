"""The canopen package as the master in real time (hilbridge.benchmarks.canopen_realtime): it runs
against firmware-sim in real time and reports the figures ours reports (no timing is judged)."""

from __future__ import annotations

from hilbridge.benchmarks.canopen_realtime import in_namespace


def test_canopen_master_runs_at_1khz_and_reports_its_cycles():
    r = in_namespace(1.0)
    assert "skipped" not in r, r
    assert 700 <= r["cycles"] <= 1400, r["cycles"]  # SYNCs of 1 s at 1 kHz came back (stalls allowed)
    assert r["callback_errors"] == 0
    assert 0 <= r["missed"] == r["stale_cycles"] + r["skipped_ticks"] <= r["cycles"] + r["skipped_ticks"]
    assert r["sync_interval_us"]["p50"] is not None and 500 < r["sync_interval_us"]["p50"] < 5000
    assert r["tpdo_after_sync_us"]["p50"] is not None, "some cycles were complete"
