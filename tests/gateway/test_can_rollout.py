"""One fixed-gain episode through the loop and the safety layer on MuJoCo and on the CAN backend
(the simulated motor board behind python-can's virtual buses).

Tolerance on the return: 3 %. Quantisation-sized perturbations of MuJoCo's own loop (joint
positions and velocities off by up to half a CAN step, torques cut by up to one truncation
step, uniformly at random) move this task's return by up to 2.5 % (8 seeds at each of mu = 0.3,
0.6, 0.9, 1.2, 1.5; docs/deploy_can.md), the contact phase amplifying small differences; the CAN
episodes differ from MuJoCo's by 0.3 to 1.9 % at those contexts.
"""

import pytest

from gateway.rollout import EpisodeRunner
from hal.registry import create_backend
from robots import load_robot
from rt_controller.controllers import fixed_gain_params
from sim_backend.tasks import task_spec

RETURN_TOLERANCE = 0.03


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


def test_the_same_episode_succeeds_on_can_with_the_return_within_tolerance(panda):
    spec, mu = task_spec("insertion_panda"), 0.9
    theta = fixed_gain_params(spec.baseline_stiffness(mu), spec.effective_mass, 3)
    ref = EpisodeRunner("insertion_panda", panda).run(theta, mu)
    backend = create_backend("can", panda, "insertion_panda")
    try:
        runner = EpisodeRunner("insertion_panda", panda, backend=backend)
        got = runner.run(theta, mu)
        again = runner.run(theta, mu)  # a scene reset restarts the motors too: no history
    finally:
        backend.close()
    assert again.info == got.info
    assert ref.info["success"] and got.info["success"]
    assert abs(got.info["return"] - ref.info["return"]) <= RETURN_TOLERANCE * abs(ref.info["return"])
    assert not any(e["kind"].startswith("mode_") for e in got.safety_events)  # no safety trip
    assert got.loop["stopped_by"] == ref.loop["stopped_by"]
