"""The learned family's initial policy (``z = 0``: ``S^0 = k0 I`` critically damped, the robot file's
references otherwise) over a grid of contexts, for candidate cold-start stiffnesses ``k0``: how many
contexts it seats, breaks or times out on, and its mean return. The measurement behind a task file's
``search.cold_start_k0`` (an initial policy that seats at most ~20-30 % of contexts), e.g.
``python scripts/cold_start.py fragile2d 25 300,600,1000,2000,3000``."""

import json
import sys

import numpy as np

from gateway.batch import BatchRunner
from learner.parameterization import family_for
from tasks import DAMAGED, load_task


def main() -> None:
    task, count, k0s = sys.argv[1], int(sys.argv[2]), [float(k) for k in sys.argv[3].split(",")]
    spec = load_task(task)
    contexts = spec.context.grid(count)
    runner = BatchRunner(spec)
    for k0 in k0s:
        family = family_for(spec, k0=k0)
        theta = family.to_theta(np.zeros(family.size))
        infos = [r.info for r in runner.run([(theta, mu) for mu in contexts])]
        seated = [mu for mu, i in zip(contexts, infos) if i["success"]]
        damaged = [mu for mu, i in zip(contexts, infos) if (i["aborted"] or "").startswith(DAMAGED)]
        print(json.dumps({"k0": k0, "contexts": count, "seated": len(seated), "seated_fraction": len(seated) / count,
                          "seated_at": seated, "damaged": len(damaged), "damaged_at": damaged,
                          "safety": sum((i["aborted"] or "").startswith("safety:") for i in infos),
                          "mean_return": float(np.mean([i["return"] for i in infos]))}))


if __name__ == "__main__":
    main()
