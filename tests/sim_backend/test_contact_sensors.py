"""The scenes' contact sensors (``sim_backend.env.with_contact_sensors``) report what MuJoCo's
contact list holds: the count of all contacts is ``ncon`` and the peg's normal force is the sum of
its elliptic contacts' first constraint rows, on every step of a seating episode on both tasks
(the batched path reads only the sensors; the single path's peak force too)."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params
from sim_backend.env import contacts_of


def _normal_force_from_contact_list(env) -> float:
    d, peg = env.data, env.model.geom("peg").id
    contacts = [d.contact[k] for k in range(d.ncon)]
    return float(sum(abs(d.efc_force[c.efc_address]) for c in contacts if peg in (c.geom1, c.geom2)))


@pytest.mark.parametrize("task", ["insertion2d", "insertion_panda"])
def test_the_contact_sensors_count_every_contact_and_sum_the_pegs_normal_forces(task):
    runner = EpisodeRunner(task)
    env = runner.backend.env
    seen = []
    step = env.advance

    def advance_and_compare(tau):
        step(tau)
        touching, force = contacts_of(np.ascontiguousarray(env.data.sensordata[env.contact_sensors]))
        seen.append((touching, env.data.ncon > 0, force, _normal_force_from_contact_list(env)))

    env.advance = advance_and_compare  # the backend's step, observed after each call
    spec = env.spec
    result = runner.run(fixed_gain_params(spec.baseline_stiffness(1.5), spec.effective_mass, runner.dim), 1.5)
    assert result.info["success"]
    assert all(touching == in_contact for touching, in_contact, _, _ in seen)
    assert [force for *_, force, _ in seen] == pytest.approx([listed for *_, listed in seen], rel=1e-12, abs=1e-12)
    assert sum(force > 0 for *_, force, _ in seen) > 10  # the peg pressed on the slot
    assert result.info["peak_contact_force"] == max(force for *_, force, _ in seen)


def test_more_contacts_than_the_sensors_slots_is_an_error_not_a_smaller_force():
    from sim_backend.env import CONTACT_SENSORS_SIZE, PEG_CONTACT_SLOTS

    block = np.zeros(CONTACT_SENSORS_SIZE)
    block[0] = block[1] = PEG_CONTACT_SLOTS + 1
    with pytest.raises(ValueError, match="PEG_CONTACT_SLOTS"):
        contacts_of(block)


def test_the_contact_readers_are_compiled_at_import_not_at_a_loops_first_contact():
    """A lockstep driver answers each command within hal.zenoh_backend.LOCKSTEP_TIMEOUT_S (1 s): a
    lazy compile (or cache load) at its first contact made its answer late and the backend read a
    stale state (the gravity-mode and lockstep comparisons failed)."""
    import subprocess
    import sys

    code = ("import sim_backend.env as e; "
            "print(len(e.peg_normal_force.overloads), len(e.contacts_of.overloads))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "1"]
