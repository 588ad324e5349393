"""The thesis's experiments end to end (chapter 4): CREPS and EREPS on the thesis's two tasks and
fragile2d (where the part decides success, issue 18) from a cold start, then Figs. 4.2-4.5 and
``results.json`` with every number behind them: the runs, the profiles, the thesis's claims per
task and CREPS against EREPS (``learner.compare``: rollouts to 95 %, final return, bootstrap
intervals).

Protocol (thesis 4.2): 10 seeds, 25 iterations of 10 rollouts with contexts from the task's range,
epsilon 1.0, after every iteration the policy's mean evaluated on 10 fresh contexts; iteration 0
is the initial policy, a cold start that seats at most 20 % of contexts (the task file's
``search.cold_start_k0``).
After training, every seed's final CREPS mean and the hand-tuned fixed gains
(``TaskSpec.baseline_stiffness``) run at ``FIGURE_POINTS`` contexts over the task's range: their
stiffness traces (Fig. 4.4)
and times to seat (Fig. 4.5). ``quick`` is the same pipeline on 2 seeds and 4 iterations.

The configuration is a choice (``family``, ``context_ridge``, any ``TrainConfig`` field; the
ridge for CREPS only, EREPS having no context features) and ``results.json`` records it. A
report is made of seeds trained under the configuration it is given: a seed whose checkpoint
says otherwise is refused, naming the field, never mixed in.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from gateway.protocol import RolloutRequest, to_standard
from learner.clients import InProcessClient, RolloutClient
from learner.compare import compare
from learner.experiment import manifest_differences, manifest_of, read_manifest, run_experiment, summarize
from gateway.files import write_atomic
from learner.files import read_json_object
from learner.plots import plot_insertion_times, plot_stiffness_over_seeds, plot_training_figure
from learner.trainer import CREPS_ONLY_FIELDS, TrainConfig, Trainer, with_earlier_fields
from rt_controller.controllers import fixed_gain_params
from tasks import TaskSpec, load_task

TASKS = ("insertion2d", "insertion_panda", "fragile2d")
ALGOS = ("creps", "ereps")
FIGURE_POINTS = 5  # contexts of Figs. 4.4 and 4.5: evenly over the task's range (0.3, 0.6, ..., 1.5)
FIGURES = {"insertion2d": "fig4_2_insertion2d.png", "insertion_panda": "fig4_3_insertion_panda.png"}  # thesis numbering


def training_figure(task: str) -> str:
    """The file name of ``task``'s training figure (Figs. 4.2 and 4.3 for the thesis's tasks)."""
    return FIGURES.get(task, f"training_{task}.png")


def protocol(quick: bool) -> dict:
    """Seeds and the training protocol: the thesis's, or the quick one."""
    if quick:
        return {"seeds": [0, 1], "iterations": 4, "rollouts": 10, "eval_contexts": 10, "epsilon": 1.0}
    return {"seeds": list(range(10)), "iterations": 25, "rollouts": 10, "eval_contexts": 10, "epsilon": 1.0}


def _run_options(task: TaskSpec, algo: str, proto: dict) -> dict:
    """The ``TrainConfig`` fields of ``task`` and ``algo`` under ``proto``: the cold start's
    ``k0_ref`` unless ``proto`` sets it, and the fields of CREPS's update (``context_ridge``,
    ``context_alpha``, ...: ``learner.trainer.CREPS_ONLY_FIELDS``) for CREPS only (EREPS has no
    context features)."""
    options = {"k0_ref": task.search.cold_start_k0, **proto}
    if algo == "ereps":
        for name in CREPS_ONLY_FIELDS:
            options.pop(name, None)
    return options


def final_trainers(base: TrainConfig, seeds: list[int], run_dir: Path, client: RolloutClient) -> list[Trainer]:
    """The finished trainers of a run directory (each resumes from its final checkpoint)."""
    return [Trainer(replace(base, seed=seed), client, run_dir / f"seed_{seed}") for seed in seeds]


def profile_runs(spec: TaskSpec, trainers: list[Trainer], client: RolloutClient) -> dict:
    """Every seed's final mean and the fixed gains at the figures' contexts: traces, times, gains."""
    task, contexts = spec.name, spec.context.grid(FIGURE_POINTS)
    family = trainers[0].family
    requests = [RolloutRequest(task, mu, family.to_theta(t.learner.mean(mu)).to_dict(), f"fig-{t.config.seed}-{mu}")
                for t in trainers for mu in contexts]
    requests += [RolloutRequest(task, mu, fixed_gain_params(spec.baseline_stiffness(mu), spec.effective_mass,
                                                            family.dim).to_dict(), f"fig-fixed-{mu}")
                 for mu in contexts]
    replies = client.run(requests)
    learned, fixed = replies[: -len(contexts)], replies[-len(contexts):]
    n = len(contexts)
    per_seed = [{"seed": t.config.seed,
                 "contexts": {str(mu): {"success": r.success, "insertion_time_s": r.insertion_time_s, "return": r.return_,
                                        "trace": r.stiffness_trace, **family.summary(t.learner.mean(mu))}
                              for mu, r in zip(contexts, learned[i * n:(i + 1) * n])}}
                for i, t in enumerate(trainers)]
    return {"period_s": fixed[0].trace_period_s, "contexts": list(contexts), "learned": per_seed,
            "fixed": {str(mu): {"stiffness": spec.baseline_stiffness(mu), "success": r.success,
                                "insertion_time_s": r.insertion_time_s, "return": r.return_, "trace": r.stiffness_trace}
                      for mu, r in zip(contexts, fixed)}}


def claims(runs: dict, profiles: dict) -> dict:
    """The thesis's claims, measured: CREPS at 100 % (and >= 95 %) on every seed, EREPS below,
    stiffness higher in free space than near the goal, lower stiffness near the goal for lower
    friction (Spearman rank correlation of context and ``||S^0||`` per seed; None for a seed whose
    ``||S^0||`` is the same at every context, and the mean over the seeds that have one), learned
    faster."""
    out: dict = {}
    for task in runs:
        creps, ereps = runs[task].get("creps"), runs[task].get("ereps")
        entry: dict = {}
        if creps:
            final = creps["final_eval_success"]
            entry["creps_all_seeds_100"] = all(s >= 1.0 for s in final)
            entry["creps_all_seeds_95"] = all(s >= 0.95 for s in final)
            entry["creps_rollouts_to_95"] = creps["rollouts_to_95"]
        if creps and ereps:
            entry["ereps_final_success_mean"] = float(np.mean(ereps["final_eval_success"]))
            entry["creps_final_success_mean"] = float(np.mean(creps["final_eval_success"]))
            entry["ereps_clearly_below"] = entry["ereps_final_success_mean"] <= entry["creps_final_success_mean"] - 0.2
        prof = profiles.get(task)
        if prof:
            contexts = prof["contexts"]
            rhos, free_vs_goal, faster = [], [], []
            for seed in prof["learned"]:
                k_goal = [float(np.max(seed["contexts"][str(mu)]["k0_eig"])) for mu in contexts]
                varies = np.ptp(k_goal) > 0  # a context-free policy (CREPS's test never opened) has no rank
                rhos.append(float(spearmanr(contexts, k_goal).statistic) if varies else None)
                for mu in contexts:
                    trace = seed["contexts"][str(mu)]["trace"]
                    if trace:
                        free_vs_goal.append(trace[0] > float(np.max(seed["contexts"][str(mu)]["k0_eig"])) * 1.05)
            times = {kind: {} for kind in ("learned", "fixed")}
            for mu in contexts:
                seated = [s["contexts"][str(mu)]["insertion_time_s"] for s in prof["learned"]
                          if s["contexts"][str(mu)]["success"]]
                times["learned"][str(mu)] = float(np.mean(seated)) if seated else None
                times["fixed"][str(mu)] = prof["fixed"][str(mu)]["insertion_time_s"]
                if times["learned"][str(mu)] is not None and times["fixed"][str(mu)] is not None:
                    faster.append(times["learned"][str(mu)] < times["fixed"][str(mu)])
            entry["spearman_context_vs_goal_stiffness"] = rhos
            ranked = [rho for rho in rhos if rho is not None]
            entry["spearman_mean"] = float(np.mean(ranked)) if ranked else None
            entry["free_space_stiffer_fraction"] = float(np.mean(free_vs_goal)) if free_vs_goal else None
            entry["insertion_time_s"] = times
            learned_mean = [v for v in times["learned"].values() if v is not None]
            fixed_mean = [v for v in times["fixed"].values() if v is not None]
            entry["mean_time_learned_s"] = float(np.mean(learned_mean)) if learned_mean else None
            entry["mean_time_fixed_s"] = float(np.mean(fixed_mean)) if fixed_mean else None
            entry["learned_faster_fraction"] = float(np.mean(faster)) if faster else None
        out[task] = entry
    return out


def finished_seeds(run_dir: Path, base: TrainConfig, seeds: list[int]) -> list[int]:
    """The seeds whose run in ``run_dir`` has completed ``base``'s iterations. A seed trained
    under another configuration (its checkpoint's config, read with the fields added since at
    their earlier values) is a ValueError naming the fields that differ: a report never mixes
    configurations. The run directory's ``experiment.json`` must record the same configuration
    (an edited one is refused, naming the fields)."""
    done = []
    for seed in seeds:
        path = run_dir / f"seed_{seed}" / "checkpoint.json"
        if not path.is_file():
            continue
        state = read_json_object(path, "report")
        stored, wanted = with_earlier_fields(state.get("config")), asdict(replace(base, seed=seed))
        if not isinstance(stored, dict):
            raise ValueError(f"report: {path}: config: expected a JSON object, got {stored!r:.40}")
        differs = sorted(k for k in set(stored) | set(wanted) if stored.get(k, "missing") != wanted.get(k, "missing"))
        if differs:
            said = ", ".join(f"{k} {stored.get(k, 'missing')!r:.30} (the flags: {wanted.get(k, 'missing')!r:.30})"
                             for k in differs[:3])
            raise ValueError(f"report: {', '.join(differs)}: {path} was trained with {said}; expected the configuration "
                             f"the seeds were trained with (give its flags), nothing written")
        if state.get("iteration") == base.iterations + 1:
            done.append(seed)
    recorded = read_manifest(run_dir, "report") if done else None
    if recorded is not None:
        differs = manifest_differences(recorded, manifest_of(base, seeds), ignore=("seeds",))
        if differs:
            raise ValueError(f"report: {run_dir / 'experiment.json'} records another experiment ({differs[:240]}); "
                             f"expected the configuration the seeds were trained with (give its flags), nothing written")
    return done


def reproduce(out: str | Path, quick: bool = False, workers: int | None = None, tasks=TASKS, algos=ALGOS,
              seeds: list[int] | None = None, quiet: bool = False, report: bool = False,
              client: RolloutClient | None = None, seeds_on_ray: bool = False, **overrides) -> dict:
    """Run the experiments into ``out`` (resumable: finished seeds are reused) and write the figures
    and ``results.json``; returns the results. ``tasks``: shipped tasks' names or task files (a
    run directory per task's name). ``overrides`` are ``TrainConfig`` fields (``family``,
    ``context_ridge``, ...), checked for every task and algorithm before anything is made. With
    ``report`` nothing is trained: each configuration's finished seeds (of ``seeds``, trained
    under this configuration) make the figures, and ``results.json`` lists them. ``client``: where
    the rollouts run (default in-process, ``workers`` processes); ``seeds_on_ray``: each seed as a
    Ray task (``learner.ray_client``)."""
    out = Path(out)
    specs = {spec.name: (str(task), spec) for task, spec in ((t, load_task(t)) for t in tasks)}
    if len(specs) != len(tasks):
        raise ValueError(f"tasks: expected distinct tasks, got {[str(t) for t in tasks]!r:.120}")
    proto = protocol(quick)
    seeds = seeds or proto.pop("seeds")
    proto.pop("seeds", None)
    proto.update(overrides)
    configs = {(name, algo): TrainConfig(task=task, algo=algo, seed=seeds[0], **_run_options(spec, algo, proto))
               for name, (task, spec) in specs.items() for algo in algos}
    used = {f"{name}_{algo}": finished_seeds(out / f"{name}_{algo}", configs[name, algo], seeds) if report else seeds
            for name in specs for algo in algos}
    if not any(used.values()):
        raise ValueError(f"report: no seed of {seeds} has finished {proto['iterations']} iterations in any "
                         f"configuration under {str(out)!r:.80}; nothing written")
    out.mkdir(parents=True, exist_ok=True)
    own_client = client is None
    client = client or InProcessClient(workers, tasks=tuple(spec for _, spec in specs.values()))
    runs: dict = {name: {} for name in specs}
    profiles: dict = {}
    try:
        for name, (task, spec) in specs.items():
            for algo in algos:
                run_dir = out / f"{name}_{algo}"
                these = used[f"{name}_{algo}"]
                if these and report:
                    runs[name][algo] = summarize(final_trainers(configs[name, algo], these, run_dir, client))
                elif these:
                    runs[name][algo] = run_experiment(task, algo, these, run_dir, client=client, quiet=quiet,
                                                      seeds_on_ray=seeds_on_ray, **_run_options(spec, algo, proto))
            if "creps" in runs[name]:
                trainers = final_trainers(configs[name, "creps"], used[f"{name}_creps"], out / f"{name}_creps", client)
                profiles[name] = profile_runs(spec, trainers, client)
    finally:
        if own_client:
            client.close()
    chosen = next(iter(configs.values()))
    # the fields of CREPS's update that EREPS's runs did not take (_run_options), as each algorithm ran
    # them: context_ridge always (EREPS: 0, it has no ridge), the others when overridden
    per_algo = {name: {algo: getattr(config, name) for (_, algo), config in configs.items()}
                for name in CREPS_ONLY_FIELDS if name == "context_ridge" or name in proto}
    results = {"protocol": {**proto, "family": chosen.family, **per_algo, "seeds": used,
                            "cold_start_k0": {name: spec.search.cold_start_k0 for name, (_, spec) in specs.items()},
                            "quick": quick, "report": report},
               "runs": runs, "profiles": profiles, "claims": claims(runs, profiles),
               "comparison": {name: compare(runs[name]["creps"], runs[name]["ereps"])
                              for name in specs if {"creps", "ereps"} <= set(runs[name])
                              and min(len(runs[name][a]["seeds"]) for a in ("creps", "ereps")) >= 2}}
    for name in specs:
        if runs[name]:
            plot_training_figure(runs[name], out / training_figure(name), f"{name}: CREPS vs EREPS from a cold start")
        if name in profiles:
            prof = profiles[name]
            learned = {mu: [s["contexts"][str(mu)]["trace"] for s in prof["learned"]] for mu in prof["contexts"]}
            fixed = {mu: prof["fixed"][str(mu)]["trace"] for mu in prof["contexts"]}
            plot_stiffness_over_seeds(learned, fixed, prof["period_s"], out / f"fig4_4_{name}.png",
                                      f"{name}: learned CREPS (solid, mean of {len(prof['learned'])} seeds) vs fixed (dotted)")
    times = {name: results["claims"][name]["insertion_time_s"] for name in profiles}
    if times:
        plot_insertion_times(times, out / "fig4_5.png", "time to seat: learned (mean over seeds) vs hand-tuned fixed")
    write_atomic(out / "results.json", json.dumps(to_standard(results), allow_nan=False))  # standard JSON: no NaN
    return results
