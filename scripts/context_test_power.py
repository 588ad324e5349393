"""Whether a thesis-protocol batch shows a context effect at all: every update of recorded EREPS runs
replayed through CREPS's default update with its context step held closed (EREPS's update to the last
bit: each replayed mean is checked against the mean the run recorded at that iteration), and on each
update's kept samples the p-values of three permutation tests of a context effect:

- ``episodic``: the default's test (``learner.reps.context_test_p``, the replayed update's own): the
  whitened deviations from the policy's mean, weighted by the episodic dual's weights, against the
  centred context features;
- ``halves``: the samples split at the median context, each half weighted by its own episodic dual (its
  own z-scored returns, so an easy half does not take the weight), the statistic the squared whitened
  distance between the halves' weighted mean deviations;
- ``returns``: the interaction of the deviations and the context features in the returns (their normal
  scores), the score of the interaction terms on the residuals of a model with both main effects.

Each recomputes its whole statistic for each of the ``learner.reps.PERMUTATIONS`` shuffles of the contexts over the
samples (contexts drawn independently of the context-free policy's samples: a valid null wherever the
returns do not depend on the context). ``--null shuffle`` first shuffles the contexts across each
seed's whole run, which removes any dependence on them: the rates the tests give without an effect (and
without the context's main effect on the returns, which in a batch lowers the episodic and returns tests'
rates with or without an effect: docs/RESULTS.md, section 7). The closed update being blind to the
contexts, the shuffled replay is checked against the recorded means too. The replay reads the rollouts its
checkpoint counts, and only if their SHA-256 is the checkpoint's: an edited line (a context included,
which the means cannot show) is refused before anything replays.

``python scripts/context_test_power.py [--null shuffle] [--level 0.01] [--out FILE] RUN...`` (EREPS run
directories of ``civic train`` / ``learning_ablation.py``); prints, per test, how many seeds a test at
``--level`` would have opened (latched at its first p-value at or below the level), the share of all
updates at or below 0.05 and ``--level``, and on how many seeds the whole run's evidence rejects at 0.05:
Fisher's combination of the p-values of the updates whose kept samples do not overlap (every
``reuse + 1``-th). How strong the evidence is per window: each disjoint window's p-value as a normal
score ``z = Phi^-1(1 - p_mid)`` (the mid-p, half a permutation step below ``p``, so a window without an
effect scores 0 on average), their mean and standard error over all seeds' windows (all, and the late
half's), and the windows a run would need for its Stouffer combination ``sum z / sqrt(n)`` to reach
``Phi^-1(1 - level)`` on average at that mean (``n = (Phi^-1(1 - level) / mean z)^2``, at least 1: a
run of ``n`` such windows reaches the level half the time; none when the mean is not positive, zero to
rounding or of no window; the standard error counts the windows as independent, none of one window).
``--out`` is written (replaced) once every seed has replayed: a run that is refused leaves no file.
``--rows FILE...`` summarises rows an earlier ``--out`` wrote instead of replaying runs (each file and
seed once, of one null; p-values on the permutations' grid, one per update of each test, ``kept`` at
most the updates).
docs/RESULTS.md, section 7.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2, norm, rankdata

from learner.files import read_json_object
from learner.reps import PERMUTATIONS, halves_test_p, permutation_order, permutation_p_value
from learner.trainer import CREPS_ONLY_FIELDS, TrainConfig, checked_log_prefix, make_learner, with_earlier_fields

TESTS = ("episodic", "halves", "returns")


def returns_p(features: NDArray, deviations: NDArray, returns: NDArray, q: NDArray, ridge: float = 1.0) -> float:
    """The ``returns`` test's p-value (module docstring): ``features`` the context features without the
    bias (n, k), a ``ridge`` on the deviations' main effect (15-28 of them against 10-40 samples)."""
    n, d = deviations.shape
    y = norm.ppf((rankdata(returns) - 0.5) / n)
    F = features[permutation_order(n)]
    F = F - np.einsum("i,bik->bk", q, F)[:, None, :]
    X = np.concatenate([np.ones(F.shape[:2] + (1,)), F, np.broadcast_to(deviations, F.shape[:2] + (d,))], axis=2)
    penalty = np.diag(np.r_[np.full(1 + F.shape[2], 1e-9), np.full(d, ridge)])
    beta = np.linalg.solve(np.einsum("bik,i,bil->bkl", X, q, X) + penalty, np.einsum("bik,i,i->bk", X, q, y)[..., None])
    residual = y - np.einsum("bik,bk->bi", X, beta[..., 0])
    score = np.einsum("bi,i,bik,id->bkd", residual, q, F, deviations)
    return permutation_p_value(np.einsum("bkd,bkd->b", score, score))


def recorded_batches(seed_dir: Path, state: dict) -> tuple[list[tuple[NDArray, NDArray, NDArray]], dict[int, NDArray]]:
    """A seed's training batches (contexts, z, returns) in order and its evaluated mean per iteration,
    from the rollouts its checkpoint ``state`` counts and whose digest it holds."""
    log = seed_dir / "rollouts.jsonl"
    lines, sha256 = state.get("log_lines"), state.get("log_sha256")
    if type(lines) is not int or lines < 0 or not isinstance(sha256, str):  # not true, 3.0 or -1 (a slice)
        raise ValueError(f"run: {seed_dir / 'checkpoint.json'}: expected the log's line count and digest "
                         f"(log_lines a non-negative integer, log_sha256 a string), got {lines!r:.20} and "
                         f"{sha256!r:.70}")
    try:
        prefix = checked_log_prefix(log, lines, sha256)
    except ValueError as err:
        raise ValueError(f"run: {err}") from None
    batches: dict[int, list[dict]] = {}
    means: dict[int, NDArray] = {}
    for number, line in enumerate(prefix.splitlines(), start=1):  # the lines the digest counts, bytes
        try:
            row = json.loads(line)  # not UTF-8: a UnicodeDecodeError, a ValueError
            kind, iteration = row["kind"], row["iteration"]
            if kind == "train":
                batches.setdefault(iteration, []).append((float(row["context"]), row["z"], float(row["return"])))
            else:
                means.setdefault(iteration, np.array(row["z"], dtype=float))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise ValueError(f"run: {log} line {number}: expected a rollout row with kind, iteration, context, z and "
                             f"return, got {line!r:.80} ({type(err).__name__}: {err!s:.60})") from None
    if not batches:
        raise ValueError(f"run: {log} holds no train rows (expected a run's training batches)")
    missing = [i for i in sorted(batches) if i not in means]
    if missing:
        raise ValueError(f"run: {log} has no evaluated mean at iteration {missing[0]} (expected an eval row after "
                         f"each training batch, the replay's check)")
    try:
        return [tuple(np.array(column, dtype=float) for column in zip(*batches[i])) for i in sorted(batches)], means
    except ValueError:
        raise ValueError(f"run: {log}: expected the z of one iteration's train rows of one length") from None


def replayed_p_values(seed_dir: Path, null: bool) -> dict:
    """Every update's p-value of each test on a recorded EREPS seed (module docstring), and ``kept``:
    the batches an update keeps (``reuse + 1``)."""
    state = read_json_object(seed_dir / "checkpoint.json", "run")
    try:
        config = TrainConfig(**with_earlier_fields(state["config"]))
    except (KeyError, TypeError) as err:
        raise ValueError(f"run: {seed_dir / 'checkpoint.json'}: expected a config of TrainConfig's fields "
                         f"({type(err).__name__}: {err!s:.80})") from None
    if config.algo != "ereps":
        raise ValueError(f"run: {seed_dir} was trained by {config.algo}, expected an EREPS run (a context-free policy)")
    creps = TrainConfig(**{**{k: v for k, v in asdict(config).items() if k not in CREPS_ONLY_FIELDS}, "algo": "creps"})
    learner = make_learner(creps)
    learner.context_alpha = -1.0  # the test's p-value is computed and never opens the step: EREPS's update
    batches, means = recorded_batches(seed_dir, state)
    if null:
        shuffled = np.random.default_rng(config.seed).permutation(np.concatenate([b[0] for b in batches]))
        parts = np.split(shuffled, np.cumsum([len(b[0]) for b in batches])[:-1])
        batches = [(part, z, R) for part, (_, z, R) in zip(parts, batches)]
    p = {test: [] for test in TESTS}
    for iteration, (contexts, z, returns) in enumerate(batches, start=1):
        try:
            learner.keep(contexts, z, returns)
        except ValueError as err:
            raise ValueError(f"run: {seed_dir} iteration {iteration}: {err}") from None
        psi, theta, R, q = learner.kept_samples()  # what the update fits, before it moves the policy
        deviations = np.linalg.solve(np.linalg.cholesky(learner.cov), (theta - psi @ learner.W).T).T
        kept = np.concatenate([batch[3] for batch in learner.kept_batches()])  # the contexts of the kept samples
        p["halves"].append(halves_test_p(kept, deviations, R, q, learner.epsilon))
        p["returns"].append(returns_p(psi[:, 1:], deviations, R, q))
        learner.fit()
        p["episodic"].append(learner.last_context_p)
        if not np.array_equal(learner.mean(0.9), means[iteration]):  # the closed update is blind to the contexts
            raise ValueError(f"run: {seed_dir}'s replay left its recorded mean at iteration {iteration} (by "
                             f"{np.abs(learner.mean(0.9) - means[iteration]).max():.3g}); expected EREPS's update")
    return {**p, "kept": learner.reuse + 1}


def summary(rows: list[dict], test: str, level: float) -> dict:
    """How the seeds' p-values of ``test`` would have opened a test at ``level`` (module docstring)."""
    first = [next(i for i, p in enumerate(row[test], start=1) if p <= level) for row in rows
             if min(row[test]) <= level]
    every = np.concatenate([row[test] for row in rows])
    late = np.concatenate([row[test][len(row[test]) // 2:] for row in rows])
    disjoint = [np.asarray(row[test][row["kept"] - 1::row["kept"]]) for row in rows]
    combined = [chi2.sf(-2.0 * np.sum(np.log(window)), 2 * len(window)) for window in disjoint]
    z = [norm.isf(window - 0.5 / (1 + PERMUTATIONS)) for window in disjoint]  # the mid-p's normal scores
    every_z, late_z = np.concatenate(z), np.concatenate([scores[len(scores) // 2:] for scores in z])
    mean_z = float(np.mean(every_z)) if every_z.size else None  # no window: a run shorter than kept updates
    if mean_z is not None and abs(mean_z) < 1e-12:  # Phi^-1's rounding: p and 1 - p + 1/200 cancel to 1e-17
        mean_z = 0.0
    critical = norm.isf(level)  # a level of 0.5 or more: one window's mean already reaches it
    return {"test": test, "level": level, "seeds": len(rows), "opened": len(first),
            "opened_by_update_8": sum(f <= 8 for f in first),
            "first_update_median": float(np.median(first)) if first else None,
            "updates_at_or_below_0.05": round(float(np.mean(every <= 0.05)), 3),
            "updates_at_or_below_level": round(float(np.mean(every <= level)), 3),
            "late_half_at_or_below_0.05": round(float(np.mean(late <= 0.05)), 3),
            "seeds_whole_run_at_or_below_0.05": int(np.sum(np.array(combined) <= 0.05)),
            "window_z_mean": None if mean_z is None else round(mean_z, 3) + 0.0,  # + 0.0: not -0.0
            "window_z_se": round(float(np.std(every_z, ddof=1) / np.sqrt(every_z.size)), 3) if every_z.size > 1 else None,
            "late_window_z_mean": round(float(np.mean(late_z)), 3) + 0.0 if late_z.size else None,
            "windows_for_level": (max(1, math.ceil((critical / mean_z) ** 2)) if critical > 0 else 1)
            if mean_z is not None and mean_z > 0 else None}


def row_problem(row: object) -> str | None:
    """What makes ``row`` not a row of ``--out`` (the field, what was expected and what it holds), or None."""
    if not isinstance(row, dict):
        return f"a JSON object, got {type(row).__name__}"
    if row.get("null") not in ("none", "shuffle"):
        return f"null 'none' or 'shuffle', got {row.get('null')!r:.40}"
    lengths = []
    for test in TESTS:
        values = row.get(test)
        if not isinstance(values, list) or not values:
            return f"{test} a non-empty list of p-values, got {values!r:.40}"
        for update, p in enumerate(values, start=1):  # a permutation p-value: k / (1 + PERMUTATIONS), k = 1, 2, ...
            steps = p * (1 + PERMUTATIONS) if type(p) in (int, float) else math.nan
            if not (1 - 1e-9 <= steps <= 1 + PERMUTATIONS + 1e-9 and abs(steps - round(steps)) < 1e-6):
                return (f"{test} p-values of {PERMUTATIONS} permutations, multiples of 1/{1 + PERMUTATIONS} in "
                        f"[1/{1 + PERMUTATIONS}, 1], got {p!r:.40} at update {update}")
        lengths.append(len(values))
    if len(set(lengths)) > 1:
        return f"one p-value per update of each test, got {', '.join(f'{t} {n}' for t, n in zip(TESTS, lengths))}"
    kept = row.get("kept")
    if type(kept) is not int or not 1 <= kept <= lengths[0]:  # not true; a window needs kept updates
        return f"kept an integer in [1, {lengths[0]}] (the batches an update keeps, at most the updates), got {kept!r:.40}"
    return None


def saved_rows(paths: list[Path], parser: argparse.ArgumentParser) -> list[dict]:
    """The rows of earlier ``--out`` files, all of one null, each file and seed once; a parser error naming
    the file, the line and the field that is not such a row otherwise."""
    rows, seen = [], {}
    for path in paths:
        if path.resolve() in seen:
            parser.error(f"--rows: {path} given twice (expected each file once: its rows would count twice)")
        seen[path.resolve()] = path
        try:
            lines = path.read_bytes().splitlines()
        except OSError as err:
            parser.error(f"--rows: {path}: {err}")
        for number, raw in enumerate(lines, start=1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as err:
                parser.error(f"--rows: {path} line {number}: expected UTF-8 ({err})")
            try:
                row = json.loads(line)
            except (ValueError, RecursionError) as err:  # JSONDecodeError; an integer of 4300 digits; nesting
                parser.error(f"--rows: {path} line {number}: expected a row of --out (a JSON object), got "
                             f"{line[:60]!r} ({type(err).__name__}: {err!s:.60})")
            problem = row_problem(row)
            if problem:
                parser.error(f"--rows: {path} line {number}: expected a row of --out ({problem})")
            twice = [earlier for earlier in rows if "seed" in row and (earlier.get("seed"), earlier["null"])
                     == (row["seed"], row["null"])]
            if twice:
                parser.error(f"--rows: {path} line {number}: seed {row['seed']!r:.80} already read (expected each "
                             f"seed's row once: it would count twice)")
            rows.append(row)
    if not rows:
        parser.error(f"--rows: {', '.join(map(str, paths))} hold no rows")
    nulls = sorted({row["null"] for row in rows})
    if len(nulls) > 1:
        parser.error(f"--rows: expected rows of one null, got {' and '.join(nulls)}")
    return rows


def level(text: str) -> float:
    """A test level in (0, 1)."""
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a test level in (0, 1), got {text!r}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="*")
    parser.add_argument("--null", choices=("none", "shuffle"))  # none by default; --rows: the rows
    parser.add_argument("--level", type=level, default=0.01)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--rows", type=Path, nargs="+", help="summarise an earlier --out's rows instead of replaying")
    args = parser.parse_args()
    if args.rows:
        if args.runs or args.out:
            parser.error("--rows: summarises saved rows; expected no runs and no --out with it")
        rows = saved_rows(args.rows, parser)
        if args.null not in (None, rows[0]["null"]):
            parser.error(f"--null {args.null}: the rows are of null {rows[0]['null']} (expected no --null with "
                         f"--rows, or theirs)")
        for test in TESTS:
            print(json.dumps({**summary(rows, test, args.level), "null": rows[0]["null"]}))
        return
    if not args.runs:
        parser.error("runs: expected at least one EREPS run directory (or --rows FILE)")
    args.null = args.null or "none"
    named = [list(Path(run).glob("seed_*")) for run in args.runs]
    odd = [seed for seeds in named for seed in seeds if not seed.name[5:].isdigit()]
    if odd:
        parser.error(f"runs: {odd[0]} is not a seed_<n> directory (expected seed_ and a seed number)")
    seeds = [seed for run in named for seed in sorted(run, key=lambda p: int(p.name[5:]))]
    if not seeds:
        parser.error(f"runs: {', '.join(args.runs)} hold no seed_<n> directory (expected EREPS run directories)")
    if args.out and not args.out.parent.is_dir():
        parser.error(f"--out: {args.out}'s directory does not exist (expected a file in an existing directory)")
    rows = []
    for seed_dir in seeds:
        try:
            p_values = replayed_p_values(seed_dir, args.null == "shuffle")
        except (OSError, ValueError) as err:
            parser.error(str(err))
        rows.append({"seed": str(seed_dir), "null": args.null, **p_values})
    if args.out:  # written once every seed has replayed: no file of some seeds' rows
        args.out.write_text("".join(json.dumps(row) + "\n" for row in rows))
    for test in TESTS:
        print(json.dumps({**summary(rows, test, args.level), "null": args.null}))


if __name__ == "__main__":
    sys.exit(main())
