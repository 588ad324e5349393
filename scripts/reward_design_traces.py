"""Record per-step distance and effort of fixed-gain episodes (5 N/m up to a bound, 1.25x apart, 5 contexts)
for offline reward design: python scripts/reward_design_traces.py TASK HORIZON OUT.json K_MAX."""
import sys, json, time
from dataclasses import replace
import numpy as np
import sim_backend.env as E
from gateway.rollout import EpisodeRunner
from rt_controller.controllers import fixed_gain_params

task, horizon, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
kmax = float(sys.argv[4])
REC = []
orig = E.InsertionEnv.step
def step(self, tau, commanded=None):
    action = np.asarray(commanded if commanded is not None else tau, dtype=float)
    REC.append((self.distance(), float(np.linalg.norm(action - self.bias_forces()))))
    return orig(self, tau, commanded)
E.InsertionEnv.step = step
r = EpisodeRunner(task)
env = r.backend.env
env.spec = replace(env.spec, max_steps=horizon)
m = env.spec.effective_mass
ks = [5.0 * 1.25 ** i for i in range(200) if 5.0 * 1.25 ** i <= kmax]
res = []
for mu in (0.3, 0.6, 0.9, 1.2, 1.5):
    for k in ks:
        REC.clear()
        info = r.run(fixed_gain_params(k, m, r.dim), mu).info
        d = np.array(REC)
        res.append({"mu": mu, "k": k, "success": info["success"], "aborted": info["aborted"],
                    "t": info["insertion_time_s"], "start": env.start_distance,
                    "dist": d[:, 0].round(5).tolist(), "effort": d[:, 1].round(3).tolist()})
        print(mu, round(k), info["success"], info["aborted"], info["insertion_time_s"], flush=True)
json.dump(res, open(out, "w"))
