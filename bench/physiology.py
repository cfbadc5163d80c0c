"""``haptinet bench physiology`` — Fig. 2's comparison (EEG engagement, inter-participant sEMG
coherence, Solo vs Co-op) on **synthetic** signals made from the simulated people's forces.

What is measured, and what is not: simulated people have no brains or muscles. Each plays the
task (headless, virtual time, the same people and targets in both conditions); its hand force
then drives :mod:`physio.signals`' synthetic EEG (β power rising with the force's moving RMS,
:func:`physio.signals.engagement_gain`) and sEMG (eight muscles recruited by pushing or pulling,
:func:`physio.signals.muscle_activations`). Whatever differs between Solo and Co-op in the
signals therefore comes from how differently the people push in the two conditions, through a
model whose constants were fixed before this benchmark was run and are never adjusted toward
the paper's numbers (docs/design.md §10.3). The analyses are the ones a lab runs on recorded
amplifier data (:mod:`physio.engagement`, :mod:`physio.coherence`).

Design (the paper's Fig. 2: paired users, six groups): dyads drawn from the healthy
population; each member plays Solo on the group's target, and the dyad plays Haptic co-op on the
same target. Solo coherence is between the two members' simultaneous solo plays (the same
target, no coupling), as the paper's Solo condition pairs partners who do not touch. The noise
of each person's synthetic signals is the same in both conditions (common random numbers). EI
is normalised by each participant's own mean over both conditions (our reading: the paper does
not state its normalisation). Statistics: paired Wilcoxon signed-rank (:mod:`bench.stats`),
participants for EI, dyads for coherence.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.common import machine_info, publish
from devices.people.params import PersonParams

#: The muscles whose coherence rose significantly in the paper (Fig. 2E).
SIGNIFICANT_IN_PAPER = ("BB", "AD", "MD", "PD", "MT", "LD")
#: The paper's Fig. 2 / Table S9-S10 figures (Results, "Haptic interaction enhances
#: physiological engagement and interpersonal synchrony").
PAPER_EI = {
    "F3": {"solo": 0.93, "coop": 1.06, "p": 0.004},
    "F4": {"solo": 0.94, "coop": 1.06, "p": 0.037},
    "F3+F4": {"solo": 0.94, "coop": 1.06, "p": 0.009},
}
PAPER_COHERENCE = {
    "significant": list(SIGNIFICANT_IN_PAPER),
    "not_significant": ["TB", "PM"],
    "W": 21,
    "p": 0.031,
    "change_pct_excluding_tb_pm": 16.0,
}
EEG_FS = 500.0
EMG_FS = 1000.0
CONDITIONS = ("solo", "coop")
#: 2-s segments: a 16-s trial gives L = 8 independent segments (95 % limit 0.35) at 0.5 Hz
#: resolution, four bins in 1-3 Hz; 4-s segments would leave L = 4 (limit 0.63).
COHERENCE_SEGMENT_S = 2.0


@dataclass(frozen=True)
class Job:
    group: int
    trial: int
    #: "solo:<member>" or "coop".
    play: str
    people: tuple[PersonParams, ...]
    seconds: float
    seed: int
    trajectory_seed: int
    resistance_n: float


def jobs(seed: int, groups: int, trials: int, seconds: float, resistance_n: float) -> list[Job]:
    from devices.people.population import sample_cohort

    cohort = sample_cohort(seed, n_groups=groups, size=2)
    out = []
    for g, dyad in enumerate(cohort):
        for k in range(trials):
            traj = seed * 1_000_000 + g * 1000 + k
            for play, people, slot in (
                ("solo:0", (dyad[0],), 0),
                ("solo:1", (dyad[1],), 1),
                ("coop", tuple(dyad), 2),
            ):
                out.append(Job(g, k, play, people, seconds, traj * 10 + slot, traj, resistance_n))
    return out


def play(job: Job) -> dict[str, Any]:
    """One headless play: each member's hand force at 1 kHz (kept as float32 lists)."""
    from devices.headless import TrialConfig, run_trial
    from game.conditions import Condition

    config = TrialConfig(
        condition=Condition.SOLO if job.play.startswith("solo") else Condition.HAPTIC,
        users=len(job.people),
        resistance_n=job.resistance_n,
        predictor="cvmp",
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
    )
    result = run_trial(config, keep_log=True)
    assert result.log is not None
    force = np.asarray(result.log.handle_force, dtype=np.float64)
    members = [int(job.play.split(":")[1])] if job.play.startswith("solo") else [0, 1]
    return {
        "group": job.group,
        "trial": job.trial,
        "play": job.play,
        "members": members,
        "force": {m: force[:, i].astype(np.float32) for i, m in enumerate(members)},
        "score": float(result.metrics["score"]),
    }


def signal_seed(seed: int, group: int, trial: int, member: int) -> int:
    """One noise stream per person and trial, the same in Solo and Co-op."""
    return (seed * 1_000_003 + group * 1009 + trial * 31 + member) & 0x7FFFFFFF


def synthetic_eeg(force: np.ndarray, seed: int, resistance_n: float) -> np.ndarray:
    """A person's synthetic EEG (500 Hz) from its 1-kHz hand force (its own noise stream)."""
    from physio.signals import engagement_gain, synth_eeg

    f_eeg = force[:: int(EMG_FS / EEG_FS)]
    gain = engagement_gain(f_eeg, EEG_FS, reference_n=resistance_n)
    return synth_eeg(f_eeg.size, EEG_FS, np.random.default_rng([seed, 1]), beta_gain=gain)


def synthetic_emg(force: np.ndarray, seed: int) -> np.ndarray:
    """A person's synthetic sEMG (1 kHz) from its 1-kHz hand force (its own noise stream)."""
    from physio.emulate import GRIP, MAX_FORCE_N
    from physio.signals import muscle_activations, synth_semg

    act = muscle_activations(force, max_force_n=MAX_FORCE_N, grip=GRIP)
    return synth_semg(act, EMG_FS, np.random.default_rng([seed, 2]))


def force_coherence(a: np.ndarray, b: np.ndarray) -> float:
    """1-3 Hz mean coherence of two 1-kHz force traces (at 100 Hz, the sEMG's segments)."""
    from scipy import signal  # type: ignore[import-untyped]

    from physio.channels import COHERENCE_BAND_HZ

    fs = 100.0
    a100, b100 = a[:: int(EMG_FS / fs)], b[:: int(EMG_FS / fs)]
    n = round(COHERENCE_SEGMENT_S * fs)
    f, c = signal.coherence(a100, b100, fs=fs, window="hann", nperseg=n, noverlap=0)
    lo, hi = COHERENCE_BAND_HZ
    return float(np.mean(c[(f >= lo) & (f <= hi)]))


def analyse(
    plays: list[dict[str, Any]], seed: int, groups: int, trials: int, resistance_n: float
) -> dict[str, Any]:
    from physio.channels import EEG_CHANNELS, MUSCLES
    from physio.coherence import inter_participant
    from physio.engagement import engagement_series, normalise, span_mean

    by_key = {(p["group"], p["trial"], p["play"]): p for p in plays}
    ei_rows: list[dict[str, Any]] = []
    coh_rows: list[dict[str, Any]] = []
    ei_series: dict[str, list[list[float]]] = {c: [] for c in CONDITIONS}
    times: list[float] = []
    for g in range(groups):
        for member in (0, 1):
            series, labels = [], []
            for k in range(trials):
                for cond in CONDITIONS:
                    p = by_key[(g, k, f"solo:{member}" if cond == "solo" else "coop")]
                    force = np.asarray(p["force"][member], dtype=np.float64)
                    eeg = synthetic_eeg(force, signal_seed(seed, g, k, member), resistance_n)
                    series.append(engagement_series(eeg, EEG_FS, channels=EEG_CHANNELS, t0_s=0.0))
                    labels.append(cond)
            normed = normalise(series)
            row: dict[str, Any] = {"group": g, "member": member}
            for cond in CONDITIONS:
                picked = [s for s, c in zip(normed, labels, strict=True) if c == cond]
                means = [span_mean(s) for s in picked]
                row[cond] = {
                    key: float(np.mean([m[key] for m in means])) for key in ("F3", "F4", "F3+F4")
                }
                for s in picked:
                    f3 = s.channel("F3")
                    f4 = s.channel("F4")
                    ei_series[cond].append(((f3 + f4) / 2.0).tolist())
                    times = [float(t) for t in s.times_s]
            ei_rows.append(row)
        for k in range(trials):
            for cond in CONDITIONS:
                emgs = []
                for member in (0, 1):
                    p = by_key[(g, k, f"solo:{member}" if cond == "solo" else "coop")]
                    force = np.asarray(p["force"][member], dtype=np.float64)
                    emgs.append(synthetic_emg(force, signal_seed(seed, g, k, member)))
                res = inter_participant(
                    emgs[0], emgs[1], EMG_FS, MUSCLES, segment_s=COHERENCE_SEGMENT_S
                )
                forces = [
                    np.asarray(
                        by_key[(g, k, f"solo:{m}" if cond == "solo" else "coop")]["force"][m],
                        dtype=np.float64,
                    )
                    for m in (0, 1)
                ]
                coh_rows.append(
                    {
                        "group": g,
                        "trial": k,
                        "condition": cond,
                        "band_1_3": dict(res.band_mean),
                        # What the sEMG's coupling stands on: the partners' hand forces
                        # themselves (their 1-3 Hz coherence) and how hard each pushed.
                        "force_coherence_1_3": force_coherence(forces[0], forces[1]),
                        "force_rms_n": [float(np.sqrt(np.mean(f**2))) for f in forces],
                        "limit": float(res.limit),
                        "segments": int(res.segments),
                    }
                )
    return {"ei": ei_rows, "coherence": coh_rows, "ei_series": ei_series, "times_s": times}


def compare(analysis: dict[str, Any], groups: int) -> dict[str, Any]:
    from bench.stats import paired, summarise
    from physio.channels import MUSCLES

    ei_out: dict[str, Any] = {}
    for key in ("F3", "F4", "F3+F4"):
        a = [r["solo"][key] for r in analysis["ei"]]
        b = [r["coop"][key] for r in analysis["ei"]]
        ei_out[key] = {
            "solo": summarise(a).to_json(),
            "coop": summarise(b).to_json(),
            "wilcoxon": paired(a, b, ("solo", "coop")).to_json(),
        }
    coh_out: dict[str, Any] = {}
    per_group: dict[str, dict[str, list[float]]] = {c: {m: [] for m in MUSCLES} for c in CONDITIONS}
    for g in range(groups):
        for cond in CONDITIONS:
            rows = [r for r in analysis["coherence"] if r["group"] == g and r["condition"] == cond]
            for m in MUSCLES:
                per_group[cond][m].append(float(np.mean([r["band_1_3"][m] for r in rows])))
    for m in MUSCLES:
        a, b = per_group["solo"][m], per_group["coop"][m]
        coh_out[m] = {
            "solo": summarise(a).to_json(),
            "coop": summarise(b).to_json(),
            "wilcoxon": paired(a, b, ("solo", "coop")).to_json(),
        }
    keep = [m for m in MUSCLES if m not in ("TB", "PM")]
    solo_mean = float(np.mean([np.mean(per_group["solo"][m]) for m in keep]))
    coop_mean = float(np.mean([np.mean(per_group["coop"][m]) for m in keep]))
    limits = [r["limit"] for r in analysis["coherence"]]
    rows = analysis["coherence"]
    drivers = {
        cond: {
            "force_coherence_1_3": float(
                np.mean([r["force_coherence_1_3"] for r in rows if r["condition"] == cond])
            ),
            "force_rms_n": float(
                np.mean([f for r in rows if r["condition"] == cond for f in r["force_rms_n"]])
            ),
        }
        for cond in CONDITIONS
    }
    return {
        "ei": ei_out,
        "coherence": coh_out,
        "coherence_change_pct_excluding_tb_pm": 100.0 * (coop_mean - solo_mean) / solo_mean,
        "coherence_limit": float(np.mean(limits)),
        "drivers": drivers,
        "per_group_coherence": per_group,
    }


def plot(analysis: dict[str, Any], comparison: dict[str, Any], path: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from physio.channels import MUSCLES

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    t = np.asarray(analysis["times_s"])
    for cond, colour in (("solo", "tab:gray"), ("coop", "tab:red")):
        rows = np.asarray(analysis["ei_series"][cond])
        mean = rows.mean(axis=0)
        sem = rows.std(axis=0, ddof=1) / np.sqrt(rows.shape[0])
        ax1.plot(t, mean, color=colour, label=cond)
        ax1.fill_between(t, mean - sem, mean + sem, color=colour, alpha=0.2)
    ax1.axvspan(3.0, 13.0, color="k", alpha=0.05)
    ax1.set_xlabel("time in trial (s)")
    ax1.set_ylabel("normalised EI, F3+F4 (synthetic)")
    ax1.legend()
    x = np.arange(len(MUSCLES))
    for i, (cond, colour) in enumerate((("solo", "tab:gray"), ("coop", "tab:red"))):
        means = [comparison["coherence"][m][cond]["mean"] for m in MUSCLES]
        ax2.bar(x + (i - 0.5) * 0.38, means, 0.38, color=colour, label=cond)
    ax2.axhline(comparison["coherence_limit"], color="k", ls="--", lw=0.8, label="95 % limit")
    ax2.set_xticks(x, MUSCLES)
    ax2.set_ylabel("1-3 Hz sEMG coherence (synthetic)")
    ax2.legend()
    fig.suptitle("bench physiology — SYNTHETIC signals from simulated people's forces")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=2, help="trials per condition (default 2)")
    parser.add_argument(
        "--resistance", type=float, default=10.0, help="task resistance R in N (default: 10)"
    )
    # The paper's six paired groups; 16-s trials hold the 3-13 s span and a margin.
    parser.set_defaults(groups=6, seconds=16.0)


def run(args: argparse.Namespace) -> int:
    from bench.stats import format_p
    from harness.parallel import run_parallel

    if args.groups < 2 or args.trials < 1:
        raise SystemExit("bench physiology: --groups ≥ 2 and --trials ≥ 1")
    if args.seconds < 14.0:
        raise SystemExit("bench physiology: --seconds must be ≥ 14 (the EI's 3-13 s span)")
    all_jobs = jobs(args.seed, args.groups, args.trials, args.seconds, args.resistance)
    plays = run_parallel(play, all_jobs, args.workers, "physiology", quiet=args.json)
    analysis = analyse(plays, args.seed, args.groups, args.trials, args.resistance)
    comparison = compare(analysis, args.groups)
    result = {
        "benchmark": "physiology",
        "synthetic": True,
        "command": f"haptinet bench physiology --seed {args.seed} --groups {args.groups} "
        f"--trials {args.trials} --seconds {args.seconds:g}",
        "options": {
            "seed": args.seed,
            "groups": args.groups,
            "trials": args.trials,
            "seconds": args.seconds,
            "resistance_n": args.resistance,
        },
        "signals": "SYNTHETIC: physio.signals driven by each simulated person's hand force",
        "design": __doc__,
        "machine": machine_info(),
        "paper": {"ei": PAPER_EI, "coherence": PAPER_COHERENCE},
        "comparison": comparison,
        "ei_per_participant": analysis["ei"],
        "coherence_per_trial": analysis["coherence"],
        "scores": [{k: p[k] for k in ("group", "trial", "play", "score")} for p in plays],
    }

    def table() -> None:
        print("Fig. 2 on SYNTHETIC signals (simulated people's forces → physio.signals)")
        print(f"EEG engagement index, normalised, 3-13 s; n = {2 * args.groups} participants")
        print(f"{'':<7} {'Solo':>14} {'Co-op':>14} {'W':>5} {'P':>8}   paper Solo → Co-op, P")
        for key, row in comparison["ei"].items():
            w, paper = row["wilcoxon"], PAPER_EI[key]
            print(
                f"{key:<7} {row['solo']['mean']:>6.3f} ± {row['solo']['sd']:<5.3f} "
                f"{row['coop']['mean']:>6.3f} ± {row['coop']['sd']:<5.3f} "
                f"{w['statistic']:>5.1f} {format_p(w['p']):>8}   "
                f"{paper['solo']:.2f} → {paper['coop']:.2f}, P = {paper['p']}"
            )
        print(
            f"\nsEMG inter-participant coherence, 1-3 Hz mean; n = {args.groups} dyads; "
            f"95 % limit ≈ {comparison['coherence_limit']:.3f}"
        )
        print(f"{'muscle':<7} {'Solo':>14} {'Co-op':>14} {'Δ':>8} {'W':>5} {'P':>8}   paper")
        for m, row in comparison["coherence"].items():
            w = row["wilcoxon"]
            change = w.get("change_pct")
            sig = "P = 0.031" if m in SIGNIFICANT_IN_PAPER else "ns"
            print(
                f"{m:<7} {row['solo']['mean']:>6.3f} ± {row['solo']['sd']:<5.3f} "
                f"{row['coop']['mean']:>6.3f} ± {row['coop']['sd']:<5.3f} "
                f"{'—' if change is None else f'{change:+.1f} %':>8} "
                f"{w['statistic']:>5.1f} {format_p(w['p']):>8}   {sig}"
            )
        print(
            "Co-op vs Solo without TB, PM: "
            f"{comparison['coherence_change_pct_excluding_tb_pm']:+.1f} % (paper +16 %)"
        )
        d = comparison["drivers"]
        print(
            "what the signals stand on (the people's forces): RMS hand force "
            f"Solo {d['solo']['force_rms_n']:.2f} N, Co-op {d['coop']['force_rms_n']:.2f} N; "
            f"partners' 1-3 Hz force coherence Solo {d['solo']['force_coherence_1_3']:.3f}, "
            f"Co-op {d['coop']['force_coherence_1_3']:.3f}"
        )

    publish(
        "physiology",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(analysis, comparison, path),
        table,
    )
    return 0
