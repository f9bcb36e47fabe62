"""Figs. 3.25-3.26 of the thesis: SWIRL against sparse Q-learning and SVM behavioural cloning on parallel
parking and acrobot, and TSC's segmentation against an HMM (hmmlearn) on the same demonstrations.

    .venv/bin/python -m rlqopt.bench.sim_swirl     # the reduced run in docs/results/sim-swirl.md

Reward is the greedy policy's success rate on fresh starts, by the environment's own sparse reward, with
the mean episode length beside it (steps to the goal, the budget for a failure): on acrobot even a
near-random policy often swings up within 1000 steps, so the length is what separates the methods there.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from rich.console import Console
from scipy import stats

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.sim.swirl.experiment import TASKS, Curve, Task, bc_score, q_curve, swirl_model
from rlqopt.sim.swirl.tsc import TSCConfig, kinematic_features, transition_state_clustering


def _mean_ci(values: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return v.mean(axis=0), np.zeros(v.shape[1:])
    return v.mean(axis=0), stats.t.ppf(0.975, len(v) - 1) * v.std(axis=0, ddof=1) / np.sqrt(len(v))


def _trial(job: tuple[str, int, dict]) -> dict:
    from rlqopt.rl import configure_torch_threads

    configure_torch_threads(1)
    name, seed, p = job
    task = TASKS[name]
    started = time.time()
    demos = task.demonstrate(max([p["demos"], *p["swirl_demos"], *p["bc_demos"]]), seed * 1000)
    out: dict = {"swirl": {}, "bc": {}}
    for n in sorted({p["demos"], *p["swirl_demos"]}):
        reward, cloned = swirl_model(task, demos[:n], TSCConfig(seed=seed))
        rollouts = p["rollouts"] if n == p["demos"] else p["demo_rollouts"]
        out["swirl"][n] = q_curve(task, reward, cloned, rollouts, p["eval_every"], p["eval_episodes"], seed)
        print(f"  {name} trial {seed}: SWIRL with {n} demos ({time.time() - started:.0f} s)", flush=True)
    out["q"] = q_curve(task, None, None, p["rollouts"], p["eval_every"], p["eval_episodes"], seed)
    print(f"  {name} trial {seed}: Q-learning ({time.time() - started:.0f} s)", flush=True)
    for n in p["bc_demos"]:
        out["bc"][n] = bc_score(task, demos[:n], p["eval_episodes"], seed).success
    return out


def segmentation_scores(task: Task, n: int, seed: int) -> dict[str, float]:
    """Run time and agreement with the demonstrator's phases of TSC and of Gaussian HMMs."""
    from hmmlearn.hmm import GaussianHMM

    demos = task.demonstrate(n, seed)
    truth = [d.phases for d in demos]
    t0 = time.perf_counter()
    found = transition_state_clustering([d.states for d in demos], TSCConfig(seed=seed))
    tsc_s = time.perf_counter() - t0
    lengths = [len(d.actions) for d in demos]
    scores = {"tsc_s": tsc_s, "tsc_segments": float(len(found.clusters) + 1),
              "tsc_agreement": agreement(found.labels(lengths), truth)}  # fmt: skip
    features = [kinematic_features(d.states[:-1], 3, 1.0) for d in demos]
    for tag, k in (("hmm_phases", int(max(p.max() for p in truth)) + 1), ("hmm_tsc", len(found.clusters) + 1)):
        t0 = time.perf_counter()
        hmm = GaussianHMM(n_components=k, covariance_type="full", n_iter=100, random_state=seed)
        hmm.fit(np.concatenate(features), lengths)
        labels = [hmm.predict(f) for f in features]
        scores[f"{tag}_s"] = time.perf_counter() - t0
        scores[f"{tag}_states"] = float(k)
        scores[f"{tag}_agreement"] = agreement(labels, truth)
    return scores


def agreement(labels: Sequence[np.ndarray], truth: Sequence[np.ndarray]) -> float:
    """The share of steps whose segment's majority phase is their own phase (many segments may map to
    one phase, so a finer segmentation is not penalised for splitting a phase)."""
    found, true = np.concatenate(labels), np.concatenate(truth)
    majority = {s: np.bincount(true[found == s]).argmax() for s in np.unique(found)}
    return float(np.mean([majority[s] == t for s, t in zip(found, true, strict=True)]))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="parking,acrobot")
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--acrobot-trials", type=int, default=2)
    parser.add_argument("--parking-rollouts", type=int, default=1000)
    parser.add_argument("--acrobot-rollouts", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    plans = {
        "parking": {"demos": 5, "swirl_demos": [1, 20], "bc_demos": [1, 2, 5, 10, 20, 40],
                    "rollouts": args.parking_rollouts, "demo_rollouts": args.parking_rollouts // 2,
                    "eval_every": max(1, args.parking_rollouts // 10), "eval_episodes": 10},
        "acrobot": {"demos": 15, "swirl_demos": [], "bc_demos": [1, 2, 5, 15, 30],
                    "rollouts": args.acrobot_rollouts, "demo_rollouts": args.acrobot_rollouts,
                    "eval_every": max(1, args.acrobot_rollouts // 4), "eval_episodes": 5},
    }  # fmt: skip
    names = args.tasks.split(",")
    trials = {"parking": args.trials, "acrobot": args.acrobot_trials}
    jobs = [(name, seed, plans[name]) for name in names for seed in range(trials[name])]
    started = time.time()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(_trial, jobs))
    segmentation = {name: segmentation_scores(TASKS[name], 10, 0) for name in names}
    wall = time.time() - started
    by_task = {name: [r for (n, _, _), r in zip(jobs, results, strict=True) if n == name] for name in names}
    write(by_task, plans, segmentation, args, wall, argv)


def write(by_task: dict[str, list[dict]], plans: dict[str, dict], segmentation: dict[str, dict[str, float]],
          args: argparse.Namespace, wall: float, argv: Sequence[str] | None) -> None:  # fmt: skip
    import matplotlib.pyplot as plt

    rows: list[list[object]] = []
    fig, axes = plt.subplots(2, len(by_task), figsize=(6 * len(by_task), 8), squeeze=False)
    lines: list[str] = []
    for col, (name, trials) in enumerate(by_task.items()):
        plan = plans[name]
        n = plan["demos"]
        x = np.array(trials[0]["swirl"][n].rollouts)
        curves = {"SWIRL": [t["swirl"][n].success for t in trials], "Q-learning": [t["q"].success for t in trials]}
        ax = axes[0, col]
        for label, values in curves.items():
            mean, ci = _mean_ci(values)
            ax.plot(x, mean, marker="o", label=f"{label} ({n} demos)" if label == "SWIRL" else label)
            ax.fill_between(x, mean - ci, mean + ci, alpha=0.2)
            rows += [
                [name, label, n, int(r), trial, s] for trial, v in enumerate(values) for r, s in zip(x, v, strict=True)
            ]
        ax.axhline(float(np.mean([t["bc"][n] for t in trials])), ls="--", color="gray", label=f"BC ({n} demos)")
        ax.set_ylim(-0.05, 1.05)  # a 2-trial t-interval runs far outside the rate's range
        ax.set_title(f"{name}: success against rollouts")
        ax.set_xlabel("rollouts")
        ax.set_ylabel("success rate")
        ax.legend()
        swirl_mean, swirl_ci = _mean_ci(curves["SWIRL"])
        q_mean, q_ci = _mean_ci(curves["Q-learning"])
        q_max = float(q_mean.max())
        q_at = int(x[np.argmax(q_mean)])
        swirl_at = int(x[np.flatnonzero(swirl_mean >= q_max)[0]]) if (swirl_mean >= q_max).any() else None
        demo_counts = sorted(trials[0]["bc"])
        bc = _mean_ci([[t["bc"][d] for d in demo_counts] for t in trials])[0]
        ax = axes[1, col]
        ax.plot(demo_counts, bc, marker="o", label="BC (SVM)")
        rows += [[name, "BC", d, 0, trial, t["bc"][d]] for trial, t in enumerate(trials) for d in demo_counts]
        swirl_counts = sorted(trials[0]["swirl"])
        at = plan["demo_rollouts"]
        swirl_by_demos = _mean_ci([[_at(t["swirl"][d], at) for d in swirl_counts] for t in trials])[0]
        ax.plot(swirl_counts, swirl_by_demos, marker="s", label=f"SWIRL at {at} rollouts")
        ax.set_xscale("log")
        ax.set_xlabel("demonstrations")
        ax.set_ylabel("success rate")
        ax.set_title(f"{name}: success against demonstrations")
        ax.legend()
        swirl_n = float(swirl_by_demos[swirl_counts.index(n)])
        bc_competitive = next((d for d, b in zip(demo_counts, bc, strict=True) if b >= swirl_n), None)
        seg = segmentation[name]
        lines += [
            f"## {name}", "",
            f"{len(trials)} trials; {n} demonstrations; greedy success on {plan['eval_episodes']} fresh starts "
            f"every {plan['eval_every']} rollouts.", "",
            "| rollouts | SWIRL success (95% CI) | Q-learning success (95% CI) | SWIRL steps | Q-learning steps |",
            "|---|---|---|---|---|",
            *(f"| {r} | {s:.2f} +- {sc:.2f} | {q:.2f} +- {qc:.2f} | {ss:.0f} | {qs:.0f} |"
              for r, s, sc, q, qc, ss, qs in zip(x, swirl_mean, swirl_ci, q_mean, q_ci,
                                                  _mean_ci([t["swirl"][n].steps for t in trials])[0],
                                                  _mean_ci([t["q"].steps for t in trials])[0], strict=True)), "",
            f"- Q-learning's maximum: {q_max:.2f} (first at {q_at} rollouts). SWIRL reaches it at "
            + (f"{swirl_at} rollouts" if swirl_at else "no evaluated point")
            + (f": {100 * (1 - swirl_at / q_at):.0f}% fewer rollouts (goal >= 85%)." if swirl_at and q_max > 0
               else " (Q-learning never succeeded, so any success beats it; the goal is not measurable)."
               if q_max == 0 else "."),
            f"- SWIRL at {at} rollouts against demonstrations: "
            + ", ".join(f"{d}: {v:.2f}" for d, v in zip(swirl_counts, swirl_by_demos, strict=True))
            + f"; with {n}: {swirl_n:.2f}, against its best {float(max(swirl_by_demos)):.2f} (goal: within 20%).",
            "- Behavioural cloning (" + ", ".join(f"{d}: {b:.2f}" for d, b in zip(demo_counts, bc, strict=True))
            + "): it matches SWIRL's "
            + (f"{n}-demonstration success with {bc_competitive} demonstrations "
               f"({bc_competitive / n:.1f}x; goal >= 8x)." if bc_competitive
               else f"{n}-demonstration success with none of these counts."),
            "- Segmentation of 10 demonstrations against the demonstrator's phases (majority-phase agreement): "
            f"TSC {seg['tsc_agreement']:.2f} with {seg['tsc_segments']:.0f} segments in {seg['tsc_s']:.2f} s; "
            f"Gaussian HMM with {seg['hmm_phases_states']:.0f} states {seg['hmm_phases_agreement']:.2f} in "
            f"{seg['hmm_phases_s']:.2f} s, with {seg['hmm_tsc_states']:.0f} states {seg['hmm_tsc_agreement']:.2f} in "
            f"{seg['hmm_tsc_s']:.2f} s.", "",
        ]  # fmt: skip
    out = args.out
    with (out / "sim-swirl.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["task", "method", "demonstrations", "rollouts", "trial", "success"])
        writer.writerows(rows)
    save_figure(fig, out / "sim-swirl.png")
    command = " ".join(["python -m rlqopt.bench.sim_swirl", *(argv or [])])
    head = [
        "# SWIRL on parallel parking and acrobot (thesis Figs. 3.25-3.26)", "",
        f"Measured: {stamp()}; `{command}` ({wall / 60:.0f} min wall, {args.jobs} processes).", "",
        "![curves](sim-swirl.png)", "",
    ]  # fmt: skip
    (out / "sim-swirl.md").write_text("\n".join(head + lines))
    Console().print("\n".join(lines))


def _at(curve: Curve, rollouts: int) -> float:
    """A curve's success at the evaluation point `rollouts` (its last one if shorter)."""
    return float(curve.success[curve.rollouts.index(rollouts)] if rollouts in curve.rollouts else curve.success[-1])


if __name__ == "__main__":
    main()
