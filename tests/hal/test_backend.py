"""The backend interface: explicit lifecycle, lockstep MuJoCo read/write."""

from __future__ import annotations

import numpy as np
import pytest

from hal import Lifecycle, LifecycleError
from hal.fake_backend import Fault, FakeBackend
from hal.registry import create_backend
from robots import load_robot


def test_lifecycle_transitions_and_refusals():
    backend = FakeBackend(2)
    with pytest.raises(LifecycleError, match="cannot read while unconfigured"):
        backend.read()
    backend.configure()
    with pytest.raises(LifecycleError, match="cannot write while inactive"):
        backend.write(np.zeros(2))
    backend.activate()
    assert backend.state is Lifecycle.ACTIVE
    backend.error("encoder fault")
    assert backend.state is Lifecycle.ERROR and backend.error_reason == "encoder fault"
    with pytest.raises(LifecycleError, match="cannot activate while error"):
        backend.activate()
    backend.configure()
    assert backend.state is Lifecycle.INACTIVE and backend.error_reason is None


def test_mujoco_backend_steps_in_lockstep():
    backend = create_backend("mujoco", load_robot("insertion2d"), "insertion2d")
    backend.configure()
    backend.activate()
    backend.reset(0.7)
    first = backend.read()
    backend.write(np.array([10.0, 0.0]))
    second = backend.read()
    assert second.seq == first.seq + 1
    assert second.t == pytest.approx(first.t + backend.info.period)
    assert second.dq[0] > 0 and np.allclose(second.tau_measured, [10.0, 0.0])
    with pytest.raises(ValueError, match=r"tau: expected shape \(2,\), got \(7,\)"):
        backend.write(np.zeros(7))
    assert backend.info.n_joints == 2 and backend.info.joint_names == ("peg_x", "peg_y")


def test_fake_faults_validate():
    with pytest.raises(ValueError, match="kind: expected one of"):
        Fault("gremlin", 0, 1)
    with pytest.raises(ValueError, match="start, stop"):
        Fault("stale", 5, 5)
