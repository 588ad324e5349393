"""Per-robot limits come from configuration files and are validated."""

from __future__ import annotations

import numpy as np
import pytest

from robots import ROBOTS_DIR
from safety import RobotLimits, load_limits


def test_panda_limits_are_the_documented_ones():
    lim = load_limits("panda")
    np.testing.assert_allclose(lim.torque_limit, [87, 87, 87, 87, 12, 12, 12])
    assert lim.torque_rate_limit == 1000.0 and lim.max_torque_step == pytest.approx(1.0)
    np.testing.assert_allclose(lim.velocity_limit, [2.175] * 4 + [2.61] * 3)
    assert lim.watchdog_ticks == 20


def test_unknown_robot_and_bad_fields_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="shipped robots"):
        load_limits("kuka")
    bad = tmp_path / "bad.toml"
    bad.write_text((ROBOTS_DIR / "panda.toml").read_text().replace(
        "torque_limit = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]", "torque_limit = [87.0, -1.0, 87.0, 87.0, 12.0, 12.0, 12.0]"))
    with pytest.raises(ValueError, match=r"bad.toml: limits.torque_limit: expected positive"):
        load_limits(bad)
    with pytest.raises(ValueError, match="missing fields"):
        RobotLimits.from_dict({"name": "x"})
