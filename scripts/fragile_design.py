"""Fix Fragile2D's constants from fixed-gain episodes before any learner runs on it (issue 18, item 3).

Records, once, every fixed-gain episode of Insertion2D's scene (same robot, slot and loop, through
the safety layer; no damage and a 3 s horizon) over contexts x stiffnesses x damping ratios: per
step the distance, the effort and the axial coordinate, and the seated step. Then, for candidate
constants (cycle time T = max_steps, damage_speed, beta), it applies gateway.episode's rules to the
traces (the dynamics do not depend on them until the episode ends) and prints, per candidate, the
largest share of contexts one fixed stiffness seats (per damping ratio), whether every context has
a seating stiffness, and the seating gap (how much worse the best non-seating or damaging episode
returns than the best seating one, per context).

    python scripts/fragile_design.py record OUT.json [N_CONTEXTS]
    python scripts/fragile_design.py evaluate OUT.json T,... V,... BETA,...
"""

from __future__ import annotations

import json
import sys

import numpy as np


def record(out: str, n_contexts: int = 13) -> None:
    from gateway.rollout import EpisodeRunner
    from rt_controller.controllers import fixed_gain_params
    from tasks import load_task

    spec = load_task("insertion2d")
    runner = EpisodeRunner(spec)
    contexts = spec.context.grid(n_contexts)
    ks = [5.0 * 1.25 ** i for i in range(41)]
    ks = [k for k in ks if k >= 200.0]
    zetas = [0.5, 1.0, 2.0, 4.0]
    rows = []
    for mu in contexts:
        for z in zetas:
            for k in ks:
                dist, effort, axial, t = [], [], [], []

                def on_tick(tick):
                    q = tick.state.q
                    dist.append(float(np.sqrt(q @ q)))
                    effort.append(float(np.linalg.norm(tick.tau_law)))
                    axial.append(float(q[-1]))
                    t.append(float(tick.state.t))

                info = runner.run(fixed_gain_params(k, spec.effective_mass, runner.dim, z), mu, on_tick=on_tick).info
                final = runner.backend.read()
                axial.append(float(final.q[-1]))
                t.append(float(final.t))
                rows.append({"mu": mu, "zeta": z, "k": k, "success": info["success"], "steps": info["steps"],
                             "aborted": info["aborted"], "dist": dist, "effort": effort, "axial": axial, "t": t,
                             "start_distance": dist[0]})
        print(f"mu {mu} recorded", flush=True)
    with open(out, "w") as f:
        json.dump({"contexts": list(contexts), "stiffnesses": ks, "zetas": zetas, "rows": rows}, f)


def outcome(row: dict, T: int, v: float, alpha: float, beta: float, eps: float, tol: float = 0.003):
    """(seated, damaged, return) of a recorded episode under the candidate constants."""
    axial, t = np.asarray(row["axial"]), np.asarray(row["t"])
    dist, effort = np.asarray(row["dist"]), np.asarray(row["effort"])
    n = len(dist)  # charged steps; state j (0..n) is observed before step j is charged
    end, damaged = None, False
    for j in range(1, min(n, T) + 1):
        if abs(axial[j]) <= tol and abs(axial[j] - axial[j - 1]) / (t[j] - t[j - 1]) > v:
            end, damaged = j, True
            break
    seated = False
    if end is None:
        if row["success"] and n <= T:
            end, seated = n, True
        else:
            end = min(n, T)
    rewards = -(alpha * dist[:end] + np.where(dist[:end] <= eps, beta * effort[:end], 0.0))
    ret = float(rewards.sum())
    if damaged:
        ret -= alpha * row["start_distance"] * (T - end)
    elif not seated and end < T:  # recorded to 3 s but the horizon is longer: cannot happen for T <= 3000
        pass
    return seated, damaged, ret


def evaluate(path: str, Ts: list[int], vs: list[float], betas: list[float], alpha: float = 1.0, eps: float = 0.02):
    data = json.load(open(path))
    contexts, ks, zetas = data["contexts"], data["stiffnesses"], data["zetas"]
    by = {(r["mu"], r["zeta"], r["k"]): r for r in data["rows"]}
    for T in Ts:
        for v in vs:
            for beta in betas:
                res = {key: outcome(r, T, v, alpha, beta, eps) for key, r in by.items()}
                line = [f"T={T} v={v} beta={beta}:"]
                for z in zetas:
                    frac = max(sum(res[(mu, z, k)][0] for mu in contexts) for k in ks) / len(contexts)
                    covered = sum(any(res[(mu, z, k)][0] for k in ks) for mu in contexts)
                    line.append(f"z{z}: max {frac:.2f} covered {covered}/{len(contexts)}")
                gaps = []
                for mu in contexts:
                    seat = [res[(mu, 1.0, k)][2] for k in ks if res[(mu, 1.0, k)][0]]
                    fail = [res[(mu, 1.0, k)][2] for k in ks if not res[(mu, 1.0, k)][0]]
                    gaps.append((max(seat) - max(fail)) / abs(max(seat)) if seat and fail else float("nan"))
                line.append(f"gap min {np.nanmin(gaps):.2f}" if not np.all(np.isnan(gaps)) else "gap n/a")
                print("  ".join(line), flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "record":
        record(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 13)
    else:
        evaluate(sys.argv[2], [int(x) for x in sys.argv[3].split(",")], [float(x) for x in sys.argv[4].split(",")],
                 [float(x) for x in sys.argv[5].split(",")])
