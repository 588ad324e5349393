"""The move of the tasks into files changed no result: a fixed-gain episode per task and context,
run through the loop and the safety layer, returns what it returned when the tasks were code
(values measured on commit 9b8ff92 with ``civic rollout --task T --context MU --json``). Steps and
insertion times are exact; the return to 1e-4 relative: on one machine it repeats to the last digit,
but another CPU's OpenBLAS kernels round the controller's products differently and contact amplifies
it (seen on an AMD EPYC against the machine of the reference: 2e-15 on Insertion2D, 4.3e-6 on
the Panda at mu 1.5)."""

from __future__ import annotations

import pytest

from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params
from tasks import load_task

# task, mu: return, steps, insertion time (s) of the task's hand-tuned baseline at mu
BEFORE = {
    ("insertion2d", 0.3): (-37.49968039809847, 148, 0.1480000000000001),
    ("insertion2d", 1.5): (-62.069771479018, 68, 0.06800000000000005),
    ("insertion_panda", 0.3): (-21.619046480614426, 222, 0.22200000000000017),
    ("insertion_panda", 1.5): (-25.785472303106687, 169, 0.16900000000000012),
}


@pytest.mark.parametrize("task, mu", sorted(BEFORE))
def test_a_fixed_gain_rollout_returns_what_it_did_before_tasks_were_files(task, mu):
    spec = load_task(task)
    runner = EpisodeRunner(spec)
    info = runner.run(fixed_gain_params(spec.baseline_stiffness(mu), spec.effective_mass, runner.dim), mu).info
    before_return, steps, insertion_time = BEFORE[task, mu]
    assert (info["steps"], info["insertion_time_s"]) == (steps, insertion_time)
    assert info["return"] == pytest.approx(before_return, rel=1e-4, abs=0)
    assert info["success"]
