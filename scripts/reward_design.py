"""Returns of recorded fixed-gain traces under candidate (beta, eps, horizon): which meet issue 12's criteria
(python scripts/reward_design.py TRACES.json 2000,3000 [-v])."""
import sys, json, itertools
import numpy as np
tr = json.load(open(sys.argv[1]))
ctx = sorted({r["mu"] for r in tr}); ks = sorted({r["k"] for r in tr})
def table(beta, eps, H, alpha=1.0):
    R = np.zeros((len(ctx), len(ks))); S = np.zeros_like(R, dtype=bool); T = np.full(R.shape, np.nan)
    for r in tr:
        i, j = ctx.index(r["mu"]), ks.index(r["k"])
        d = np.array(r["dist"]); e = np.array(r["effort"]); n = len(d)
        step = alpha * d + beta * e * (d <= eps)
        if r["success"] and n <= H:
            R[i, j] = -step.sum(); S[i, j] = True; T[i, j] = n / 1000
        elif r["aborted"] and n < H:
            R[i, j] = -step.sum() - alpha * r["start"] * (H - n)
        else:
            R[i, j] = -step[:H].sum() - (alpha * d[-1] * (H - n) if n < H else 0)
    return R, S, T
def crit(R, S):
    out = {}
    worst_gap = np.inf
    for i in range(len(ctx)):
        seat, non = R[i][S[i]], R[i][~S[i]]
        if seat.size == 0: return None
        gap = (seat.max() - non.max()) / abs(seat.max()) if non.size else np.inf
        worst_gap = min(worst_gap, gap)
    least = [ks[np.flatnonzero(S[i])[0]] for i in range(len(ctx))]
    best = [ks[R[i].argmax()] for i in range(len(ctx))]
    per = R.max(axis=1).mean(); single = R.mean(axis=0).max()
    return dict(gap=worst_gap, least_ratio=least[-1] / least[0], best_ratio=best[-1] / best[0],
                single_loss=(per - single) / abs(per), least=[round(x) for x in least], best=[round(x) for x in best],
                best_seated=[bool(S[i, R[i].argmax()]) for i in range(len(ctx))], per=per)
if __name__ == "__main__":
    Hs = [int(x) for x in sys.argv[2].split(",")]
    for beta, eps, H in itertools.product([0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1], [0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05], Hs):
        R, S, T = table(beta, eps, H)
        c = crit(R, S)
        if c is None: continue
        ok = c["gap"] >= 0.25 and c["least_ratio"] >= 2 and c["best_ratio"] >= 2 and c["single_loss"] >= 0.10 and all(c["best_seated"])
        if ok or "-v" in sys.argv:
            print("OK " if ok else "   ", beta, eps, H, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in c.items()})
