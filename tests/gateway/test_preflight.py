"""Preflight exercises every safety check on the robot's own limits and runs the loop."""

from __future__ import annotations

import pytest

from gateway.preflight import run_preflight


def test_preflight_passes_every_check_and_reports_loop_phases():
    result = run_preflight("mujoco", "insertion_panda", duration=0.2)
    assert result["all_passed"], result["safety_checks"]
    assert len(result["safety_checks"]) == 7
    assert result["loop"]["ticks"] == 200
    assert set(result["loop"]["compute_us"]) == {"median", "p90", "p99", "max"}
    assert result["hold_drift_rad"] < 0.05  # holding, not moving


def test_unknown_backend_is_named():
    with pytest.raises(ValueError, match=r"backend: expected one of \('mujoco',\), got 'can'"):
        run_preflight("can")
