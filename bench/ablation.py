"""``haptinet bench ablation`` — the ILMP as the paper built it, beside ours, and each of our
additions removed in turn (issue 14, item 6).

The paper's ILMP (Methods, "Model training for ILMP" and "Online motion prediction") takes the
last 10 T_net of user x, v and box x (+ box v for the box model) and the target −10…+50 T_net,
is trained on single-user loaded tasks only, and is used online as it predicts. Ours
(``predictors/models/README.md``) adds the handle-force history to the inputs, co-op training
data (CVMP rooms), a second round with the first model in the loop, the guard
(``predictors/ilmp.py``) and a 2.5-ms lag of the damper's velocity. Variants:

- ``paper``: ``--paper-features``, single-user data only, guard off, damper lag 0;
- ``shipped``: ``predictors/models/ilmp_default.npz`` as it is;
- ``no_force_input``: the shipped recipe's data (base + in-the-loop), ``--paper-features``;
- ``no_coop_data``: single-user data only, our features, guard and lag on;
- ``no_in_the_loop``: the shipped recipe's first round of data only (base, incl. the CVMP co-op
  trials), trained as the shipped model is (``--hidden 64,64``);
- ``no_guard`` / ``no_damper_lag``: the shipped model with the guard off / velocity lag 0;
- ``cvmp``: the constant-velocity predictor;
- ``shipped_retrained``: the shipped recipe redone here. Retraining the first round does not
  reproduce the shipped in-the-loop dataset bit for bit (its hash differs; the base dataset's
  does not), so ``no_force_input`` is compared with this one too (``like_for_like``).

Models: ``predictors/models/ablation/<variant>.npz``, made by ``--train`` (datasets under
``data/ablation/``, the Makefile's seeds: datasets 11/12, training 0, 40 epochs) so the bench
runs from a fresh clone without training. Cohort: a population and trajectory seed used for no
design decision (``--population-seed``/``--trajectory-seed``, default 7171, reserved from the
datasets in ``haptinet/recording.py``); ``--groups`` triads in 3-user haptic co-op at R = 10 N,
constant delays 0/10/30/50 ms and the three intercity links (A–B, A–C, B–C in one triad).
Measures per (variant, triad, condition) as ``bench latency`` defines them. Statistics: every
variant vs ``shipped`` (paired Wilcoxon across triads at 30 and 50 ms and on the per-triad force
ratio slope, Holm over the variants), and ``paper`` vs ``cvmp`` (the paper's Fig. 3 claim).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.common import machine_info, publish

if TYPE_CHECKING:
    from bench.latency import NetworkCondition
    from bench.stats import Comparison
    from predictors.ilmp import ILMPOptions

REPO = Path(__file__).resolve().parent.parent
MODELS_DIR = Path("predictors/models/ablation")
DATA_DIR = Path("data/ablation")
#: A cohort never used for a design decision (reserved in haptinet/recording.py).
COHORT_SEED = 7171

VARIANTS: tuple[str, ...] = (
    "paper",
    "shipped",
    "no_force_input",
    "no_coop_data",
    "no_in_the_loop",
    "no_guard",
    "no_damper_lag",
    "cvmp",
    "shipped_retrained",
)
#: Trained variants → (datasets, extra train args). Hidden 64,64, 40 epochs, seed 0 for all,
#: as the shipped model (Makefile ``model:``).
TRAINED: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "paper": (("single-user",), ("--paper-features",)),
    "no_force_input": (("base", "in-the-loop"), ("--paper-features",)),
    "no_coop_data": (("single-user",), ()),
    "no_in_the_loop": (("base",), ()),
    "shipped_retrained": (("base", "in-the-loop"), ()),
}
#: What each variant removes (for the JSON and the README).
DESCRIPTION = {
    "paper": "the paper's inputs, single-user data only, no guard, damper lag 0",
    "shipped": "predictors/models/ilmp_default.npz (guard on, lag 2.5 ms)",
    "no_force_input": "shipped data (base + in-the-loop), the paper's inputs (no force history)",
    "no_coop_data": "single-user data only, our inputs, guard and lag on",
    "no_in_the_loop": "base data only (single-user + CVMP co-op), no in-the-loop round",
    "no_guard": "the shipped model with the guard off",
    "no_damper_lag": "the shipped model with the damper's velocity lag 0",
    "cvmp": "constant-velocity predictor",
    "shipped_retrained": "the shipped recipe retrained here (base + this run's in-the-loop "
    "data, our inputs, guard and lag on): the like-for-like reference for no_force_input",
}
MEASURES: dict[str, tuple[str, str]] = {
    "position_error_mm": ("remote-copy position error", "mm"),
    "reversal_overshoot_mm": ("reversal overshoot", "mm"),
    "force_ratio": ("force ratio vs 0 ms", ""),
    "score": ("score", "%"),
}
TESTED_LABELS = ("30ms", "50ms")
#: Paper, Fig. 3F / Results: its ILMP and CVMP (our ``paper`` and ``cvmp`` variants).
PAPER: dict[str, Any] = {
    "slope_per_10ms": {"paper": 0.009, "cvmp": 0.051},
    "position_error_mm": "ILMP vs CVMP at 30 and 50 ms: no significant difference",
    "score": "ILMP > CVMP at 50 ms, P = 0.011",
    "force_ratio": "at 30 and 50 ms all pairwise comparisons significant (ILMP closer to 1)",
    "reversal_overshoot_mm": "ILMP suppressed reversal overshoot (Fig. 3C, representative trial)",
}


# -- training ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """One ``haptinet`` command of the training recipe and the file it makes."""

    name: str
    argv: tuple[str, ...]
    output: Path  # relative to the repo root; the step is done when it exists

    @property
    def command(self) -> str:
        return "haptinet " + " ".join(self.argv)


def _dataset_step(name: str, *args: str) -> Step:
    out = DATA_DIR / name
    return Step(name, ("dataset", "--out", str(out), *args), out / "manifest.json")


def training_steps() -> list[Step]:
    """The recipe, in order: the Makefile's ``model:`` commands and seeds, outputs under
    ``data/ablation`` and ``predictors/models/ablation``."""
    d = DATA_DIR
    steps = [
        _dataset_step(
            "base",
            *("--trials", "150", "--coop-trials", "90", "--coop-delays-ms", "0,10,30,50,100"),
            *("--seed", "11"),
        ),
        # The same first 150 trials as base (same seed, the plan draws them first).
        _dataset_step("single-user", "--trials", "150", "--coop-trials", "0", "--seed", "11"),
        Step(
            "round1",
            (
                *("train", "--data", str(d / "base"), "--out", str(d / "round1.npz")),
                *("--hidden", "128,128", "--epochs", "40", "--seed", "0"),
            ),
            d / "round1.npz",
        ),
        _dataset_step(
            "in-the-loop",
            *("--trials", "0", "--coop-trials", "60", "--coop-delays-ms", "10,30,50,100"),
            *("--seed", "12", "--coop-predictor", "ilmp", "--model", str(d / "round1.npz")),
        ),
    ]
    for variant, (datasets, extra) in TRAINED.items():
        out = MODELS_DIR / f"{variant}.npz"
        steps.append(
            Step(
                variant,
                (
                    *("train", "--data", *(str(d / s) for s in datasets), "--out", str(out)),
                    *("--hidden", "64,64", "--epochs", "40", "--seed", "0", *extra),
                ),
                out,
            )
        )
    return steps


def train(retrain: bool, workers: int) -> list[dict[str, Any]]:
    """Run the missing steps (all with ``retrain``) and write the models' README."""
    import shutil
    import time

    done = []
    for step in training_steps():
        out = REPO / step.output
        if out.exists() and not retrain:
            print(f"ablation: {step.name}: {step.output} exists, kept")
            continue
        if retrain and out.exists():
            if out.name == "manifest.json":
                shutil.rmtree(out.parent)
            else:
                out.unlink()
        argv = list(step.argv)
        if argv[0] == "dataset":
            argv += ["--workers", str(workers)]
        print(f"ablation: {step.command}", flush=True)
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "haptinet", *argv], cwd=REPO, check=True)
        done.append({"step": step.name, "seconds": round(time.monotonic() - t0, 1)})
    write_models_readme()
    return done


def write_models_readme() -> Path:
    """``predictors/models/ablation/README.md``: the commands, seeds and dataset hashes, read
    from the model files' own provenance."""
    from predictors.model_file import load_model

    lines = [
        "# The ablation's ILMP models",
        "",
        "Made by `haptinet bench ablation --train` (`bench/ablation.py`, `training_steps`), so "
        "`haptinet bench ablation` runs from a fresh clone without training. The Makefile's "
        "seeds and sizes (`make model`): datasets seed 11 (base) and 12 (in-the-loop), "
        "training seed 0, 40 epochs, `--hidden 64,64` for every model here (128,128 for the "
        "first round, as in the Makefile). Datasets are written under `data/ablation/` (not "
        "committed). `shipped`, `no_guard` and `no_damper_lag` use "
        "`predictors/models/ilmp_default.npz`; the guard and the damper lag are runtime "
        "switches (`predictors.ilmp.ILMPOptions`), not in these files.",
        "",
        "## Commands, in order",
        "",
    ]
    lines += [f"{i}. `{s.command}`" for i, s in enumerate(training_steps(), 1)]
    lines += ["", "## Models", ""]
    lines += ["| file | variant | inputs (proxy) | datasets (content SHA-256) | val RMS mm/s |"]
    lines += ["|---|---|---|---|---|"]
    for variant in TRAINED:
        path = REPO / MODELS_DIR / f"{variant}.npz"
        if not path.exists():
            continue
        bundle = load_model(path)
        t = bundle.training
        sets = "; ".join(
            f"{d['recipe'].get('command', '?').split('--out ')[1].split()[0]} "
            f"({d['trials']} trials) `{d['content_sha256'][:16]}…`"
            for d in t.get("datasets", [])
        )
        rep = t.get("reports", {})
        val = ", ".join(f"{k} {v['val_rms_mm_s']:.1f}" for k, v in rep.items())
        inputs = ", ".join(bundle.proxy.features.inputs)
        lines.append(f"| `{variant}.npz` | {variant} | {inputs} | {sets} | {val} |")
    # The shipped model's own datasets, against the ones made here (same commands and seeds).
    from predictors.registry import DEFAULT_MODEL

    ours = {}
    for name in ("base", "single-user", "in-the-loop"):
        manifest = REPO / DATA_DIR / name / "manifest.json"
        if manifest.exists():
            ours[name] = json.loads(manifest.read_text())["content_sha256"]
    lines += ["", "## Against the shipped model's datasets", ""]
    for d in load_model(DEFAULT_MODEL).training.get("datasets", []):
        name = d["recipe"].get("command", "").split("--out ")[1].split()[0].split("ilmp-")[-1]
        here = ours.get(name)
        same = "identical" if here == d["content_sha256"] else f"differs (here `{here}`)"
        lines.append(f"- shipped `{name}`: `{d['content_sha256']}` — {same}")
    lines += [
        "",
        "A dataset recorded with the first-round model in the loop reproduces the shipped one "
        "only if the first round retrains bit for bit (the README of the shipped model warns "
        "that BLAS thread counts can change the last bits of the weights); where it differs, "
        "`shipped_retrained` (the shipped recipe on this run's data) is the like-for-like "
        "reference for `no_force_input`. `no_in_the_loop` needs only the base dataset.",
        "",
        "Full hashes and commands: the `training` entry of each file's spec.",
        "",
    ]
    path = REPO / MODELS_DIR / "README.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


# -- trials ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    name: str
    predictor: str
    model_path: str | None
    options: ILMPOptions | None


def variant(name: str, models_dir: Path | None = None) -> Variant:
    from predictors.ilmp import ILMPOptions

    base = models_dir if models_dir is not None else REPO / MODELS_DIR
    if name == "cvmp":
        return Variant(name, "cvmp", None, None)
    if name in TRAINED:
        opts = ILMPOptions(guard=False, velocity_lag_s=0.0) if name == "paper" else None
        return Variant(name, "ilmp", str(base / f"{name}.npz"), opts)
    if name == "shipped":
        return Variant(name, "ilmp", None, None)
    if name == "no_guard":
        return Variant(name, "ilmp", None, ILMPOptions(guard=False))
    if name == "no_damper_lag":
        return Variant(name, "ilmp", None, ILMPOptions(velocity_lag_s=0.0))
    raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")


@dataclass(frozen=True)
class Job:
    group: int
    variant: Variant
    condition: NetworkCondition
    people: tuple[Any, ...]
    seconds: float
    seed: int
    trajectory_seed: int


def trial(job: Job) -> dict[str, Any]:
    from devices.headless import TrialConfig, run_trial
    from game.conditions import Condition

    v, c = job.variant, job.condition
    config = TrialConfig(
        condition=Condition.HAPTIC,
        users=len(job.people),
        resistance_n=10.0,
        predictor=v.predictor,
        link=c.link,
        pair_links=c.pair_links,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
        model_path=v.model_path,
        ilmp_options=v.options,
    )
    m = run_trial(config).metrics
    ps = m["predictor_stats"]
    made = ps["predictions"]
    return {
        "group": job.group,
        "variant": v.name,
        "label": c.label,
        "delay_ms": c.delay_ms,
        "position_error_mm": m["position_error_mm"],
        "reversal_overshoot_mm": m["reversal_overshoot_mm"],
        "resultant_force_n": m["resultant_force_n"],
        "score": m["score"],
        "predictions": made,
        "guard_saturated_rate": ps["guard_saturated"] / made if made else None,
        "fallback_rate": ps["fallbacks"] / made if made else None,
    }


def conditions(delays: list[float], intercity_links: bool) -> list[NetworkCondition]:
    from bench.latency import constant, intercity

    out = [constant(d) for d in ([0.0] + [d for d in delays if d != 0.0])]
    if intercity_links:
        out.append(intercity())
    return out


def make_jobs(
    args: argparse.Namespace, variants: list[Variant], conds: list[NetworkCondition]
) -> list[Job]:
    from devices.people.population import sample_cohort

    cohort = sample_cohort(args.population_seed, n_groups=args.groups, size=3)
    return [
        Job(
            group=g,
            variant=v,
            condition=c,
            people=tuple(triad),
            seconds=args.seconds,
            # Same seeds across variants and conditions: only the variant or the link changes.
            seed=args.population_seed * 1000 + g,
            trajectory_seed=args.trajectory_seed * 100 + g,
        )
        for g, triad in enumerate(cohort)
        for v in variants
        for c in conds
    ]


# -- analysis ----------------------------------------------------------------------------------
def per_triad(
    trials: list[dict[str, Any]], names: list[str], conds: list[NetworkCondition]
) -> dict[str, dict[str, dict[str, list[float | None]]]]:
    """values[variant][condition][measure] = one value per triad, in group order; the force
    ratio is each triad's resultant force over its own at 0 ms (same variant)."""
    by = {(t["group"], t["variant"], t["label"]): t for t in trials}
    groups = sorted({t["group"] for t in trials})
    keys = (*MEASURES, "resultant_force_n", "guard_saturated_rate", "fallback_rate")
    out: dict[str, dict[str, dict[str, list[float | None]]]] = {}
    for v in names:
        out[v] = {}
        for c in conds:
            row: dict[str, list[float | None]] = {k: [] for k in keys}
            for g in groups:
                t = by[(g, v, c.label)]
                for k in keys:
                    if k == "force_ratio":
                        row[k].append(
                            t["resultant_force_n"] / by[(g, v, "0ms")]["resultant_force_n"]
                        )
                    else:
                        row[k].append(t[k])
            out[v][c.label] = row
    return out


def triad_slopes(
    values: dict[str, dict[str, dict[str, list[float | None]]]], conds: list[NetworkCondition]
) -> dict[str, list[float]]:
    """Per variant, each triad's force-ratio slope per 10 ms over the constant delays ≤ 50 ms
    (``game.metrics.slope_per_10ms``, through (0, 1) as Fig. 3F)."""
    from game.metrics import slope_per_10ms

    main = [c for c in conds if c.label.endswith("ms") and c.delay_ms <= 50.0]
    out: dict[str, list[float]] = {}
    for v, by_cond in values.items():
        n = len(by_cond["0ms"]["force_ratio"])
        out[v] = [
            slope_per_10ms(
                [c.delay_ms for c in main],
                [float(by_cond[c.label]["force_ratio"][g] or 0.0) for c in main],
            )
            for g in range(n)
        ]
    return out


def compare(
    values: dict[str, dict[str, dict[str, list[float | None]]]], slopes: dict[str, list[float]]
) -> dict[str, Any]:
    """Each variant vs shipped (paired Wilcoxon, Holm over the variants per measure and
    condition) and paper vs cvmp (one test each, unadjusted)."""
    from dataclasses import replace

    from bench.stats import holm, paired

    others = [v for v in values if v != "shipped"]
    families: list[tuple[str, str, dict[str, list[float | None]]]] = []
    for label in TESTED_LABELS:
        for m in MEASURES:
            if all(label in values[v] for v in values):
                families.append((m, label, {v: values[v][label][m] for v in values}))
    families.append(
        ("force_ratio_slope_per_10ms", "0-50ms", {v: list(xs) for v, xs in slopes.items()})
    )

    def test(data: dict[str, list[float | None]], a: str, b: str) -> Comparison:
        # Pairs by triad; a triad without a value in either is left out of this test.
        pairs = [
            (float(x), float(y))
            for x, y in zip(data[a], data[b], strict=True)
            if x is not None and y is not None
        ]
        return paired([x for x, _ in pairs], [y for _, y in pairs], (a, b), "wilcoxon")

    vs_shipped = []
    paper_vs_cvmp = []
    for m, label, data in families:
        if others:
            raw = [test(data, "shipped", v) for v in others]
            adj = holm([c.p for c in raw])
            for c, p in zip(raw, adj, strict=True):
                vs_shipped.append(
                    {"measure": m, "condition": label, **replace(c, p_adjusted=p).to_json()}
                )
        if "paper" in data and "cvmp" in data:
            c = test(data, "cvmp", "paper")
            paper_vs_cvmp.append({"measure": m, "condition": label, **c.to_json()})
    like = [
        {"measure": m, "condition": label, **test(data, "shipped_retrained", v).to_json()}
        for m, label, data in families
        for v in ("no_force_input",)
        if "shipped_retrained" in data and v in data
    ]
    return {"vs_shipped": vs_shipped, "paper_vs_cvmp": paper_vs_cvmp, "like_for_like": like}


def summaries(
    values: dict[str, dict[str, dict[str, list[float | None]]]], slopes: dict[str, list[float]]
) -> dict[str, Any]:
    from bench.stats import summarise

    def summ(xs: list[float | None]) -> dict[str, Any] | None:
        vals = [float(x) for x in xs if x is not None]
        return summarise(vals, resamples=2000).to_json() if len(vals) >= 2 else None

    out: dict[str, Any] = {}
    for v, by_cond in values.items():
        out[v] = {label: {k: summ(xs) for k, xs in row.items()} for label, row in by_cond.items()}
        out[v]["force_ratio_slope_per_10ms"] = summ(list(slopes[v]))
    return out


def slope_of_means(
    values: dict[str, dict[str, dict[str, list[float | None]]]], conds: list[NetworkCondition]
) -> dict[str, float]:
    """Fig. 3F's number: the slope through the mean force ratio per delay (``bench latency``)."""
    from game.metrics import slope_per_10ms

    main = [c for c in conds if c.label.endswith("ms") and c.delay_ms <= 50.0]
    return {
        v: round(
            slope_per_10ms(
                [c.delay_ms for c in main],
                [
                    float(np.mean([x for x in by[c.label]["force_ratio"] if x is not None]))
                    for c in main
                ],
            ),
            4,
        )
        for v, by in values.items()
    }


# -- output ------------------------------------------------------------------------------------
COLOURS = {
    "paper": "#8d99ae",
    "shipped": "#2a9d8f",
    "no_force_input": "#e9c46a",
    "no_coop_data": "#f4a261",
    "no_in_the_loop": "#e76f51",
    "no_guard": "#9b5de5",
    "no_damper_lag": "#00bbf9",
    "cvmp": "#d62828",
    "shipped_retrained": "#264653",
}


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    from bench.stats import stars

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = result["per_triad"]
    names = list(values)
    cmp = {
        (c["measure"], c["condition"], c["b"]): c["p_adjusted"]
        for c in result["comparisons"]["vs_shipped"]
    }
    panels = [(m, "50ms") for m in MEASURES]
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(4.0 * (len(panels) + 1), 4.4))
    rng = np.random.default_rng(0)
    for ax, (m, label) in zip(axes, panels, strict=False):
        top = 0.0
        for k, v in enumerate(names):
            ys = np.array([y for y in values[v][label][m] if y is not None], dtype=float)
            if ys.size == 0:
                continue
            ax.bar(k, ys.mean(), color=COLOURS.get(v, "#777"), alpha=0.75, width=0.7)
            ax.scatter(k + rng.uniform(-0.18, 0.18, ys.size), ys, s=9, color="k", zorder=3)
            top = max(top, float(ys.max()))
        for k, v in enumerate(names):
            p_v = cmp.get((m, label, v))
            mark = stars(p_v) if p_v is not None else ""  # shipped: no comparison
            if mark:
                ax.text(k, top * 1.04, mark, ha="center", fontsize=7)
        ax.set_ylim(0.0, top * 1.12)
        name, unit = MEASURES[m]
        ax.set_title(f"{name}, {label}", fontsize=9)
        ax.set_ylabel(unit or "ratio")
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=55, ha="right", fontsize=7)
        if m == "force_ratio":
            ax.axhline(1.0, color="k", lw=0.6, ls="--")
            lows = [y for v in names for y in values[v][label][m] if y is not None]
            ax.set_ylim(min(0.95, min(lows) - 0.01), top * 1.12)
    ax = axes[-1]
    delays = [(lab, d) for lab, d in result["conditions"] if lab.endswith("ms") and d <= 50.0]
    for v in names:
        means = [
            np.mean([y for y in values[v][lab]["force_ratio"] if y is not None])
            for lab, _ in delays
        ]
        ax.plot(
            [d for _, d in delays],
            means,
            "o-",
            color=COLOURS.get(v, "#777"),
            lw=1.2,
            label=f"{v} {result['slope_per_10ms'][v]:.3f}/10 ms",
        )
    ax.axhline(1.0, color="k", lw=0.6, ls="--")
    ax.set_title("force ratio vs delay (cf. Fig. 3F)", fontsize=9)
    ax.set_xlabel("delay (ms)")
    ax.legend(fontsize=6)
    fig.suptitle(
        "ILMP ablation: marks = each variant vs shipped, paired Wilcoxon across triads, Holm",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _mean_of(summary: dict[str, Any], v: str, label: str, key: str) -> float:
    x = summary[v].get(label, {}).get(key)
    return float(x["mean"]) if x else float("nan")


def print_table(result: dict[str, Any], names: list[str]) -> None:
    """Per variant: the means over triads; then every test, with n, test and P; then the
    paper's claims beside ``paper`` vs ``cvmp``."""
    from bench.stats import stars

    s = result["summary"]
    slope = result["slope_per_10ms"]
    print(
        f"{'variant':>15} {'err30':>6} {'err50':>6} {'ovs50':>6} {'ratio50':>7} "
        f"{'slope':>6} {'score50':>7} {'sat50':>6} {'fb50':>7}   (means over triads)"
    )
    for v in names:
        print(
            f"{v:>15} {_mean_of(s, v, '30ms', 'position_error_mm'):6.2f} "
            f"{_mean_of(s, v, '50ms', 'position_error_mm'):6.2f} "
            f"{_mean_of(s, v, '50ms', 'reversal_overshoot_mm'):6.2f} "
            f"{_mean_of(s, v, '50ms', 'force_ratio'):7.3f} {slope[v]:6.3f} "
            f"{_mean_of(s, v, '50ms', 'score'):7.1f} "
            f"{_mean_of(s, v, '50ms', 'guard_saturated_rate'):6.3f} "
            f"{_mean_of(s, v, '50ms', 'fallback_rate'):7.4f}"
        )
    print("\nvs shipped (paired Wilcoxon across triads, Holm over the variants):")
    for c in result["comparisons"]["vs_shipped"]:
        change = "   n/a" if c["change_pct"] is None else f"{c['change_pct']:+6.1f}"
        print(
            f"  {c['measure']:>27} {c['condition']:>6} {c['b']:>15}: n={c['n_a']} "
            f"change {change} %  P={c['p']:.4f}  P_Holm={c['p_adjusted']:.4f} "
            f"{stars(c['p_adjusted'])}"
        )
    if result["comparisons"]["like_for_like"]:
        print("\nno_force_input vs shipped_retrained (same data; paired Wilcoxon, unadjusted):")
    for c in result["comparisons"]["like_for_like"]:
        change = "   n/a" if c["change_pct"] is None else f"{c['change_pct']:+6.1f}"
        print(
            f"  {c['measure']:>27} {c['condition']:>6}: n={c['n_a']} change {change} %  "
            f"P={c['p']:.4f} {stars(c['p'])}"
        )
    print("\npaper vs cvmp (paired Wilcoxon), beside the paper's claim for its ILMP vs CVMP:")
    for c in result["comparisons"]["paper_vs_cvmp"]:
        claim = PAPER.get(c["measure"].replace("_slope_per_10ms", ""), "")
        print(
            f"  {c['measure']:>27} {c['condition']:>6}: n={c['n_a']} P={c['p']:.4f} "
            f"{stars(c['p']):>3}   paper: {claim}"
        )
    nan = float("nan")
    print(
        f"  slope per 10 ms: paper variant {slope.get('paper', nan):.3f} (paper's ILMP "
        f"{PAPER['slope_per_10ms']['paper']}), cvmp {slope.get('cvmp', nan):.3f} "
        f"(paper {PAPER['slope_per_10ms']['cvmp']})"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--population-seed",
        type=int,
        default=COHORT_SEED,
        help=f"cohort of triads (default: {COHORT_SEED}, used for no design decision; --seed "
        "is not used by this study)",
    )
    parser.add_argument(
        "--trajectory-seed",
        type=int,
        default=COHORT_SEED,
        help=f"targets: seed·100 + triad (default: {COHORT_SEED})",
    )
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma list (default: all)")
    parser.add_argument(
        "--delays-ms", default="0,10,30,50", help="constant delays (default: 0,10,30,50)"
    )
    parser.add_argument(
        "--no-intercity", action="store_true", help="skip the three intercity links"
    )
    parser.add_argument(
        "--train", action="store_true", help="record the datasets and train the missing models"
    )
    parser.add_argument("--retrain", action="store_true", help="redo every training step")
    parser.add_argument(
        "--train-only", action="store_true", help="with --train/--retrain: stop after training"
    )
    parser.add_argument(
        "--models-dir",
        type=Path,
        default=None,
        help=f"where the trained variants' .npz are (default: {MODELS_DIR})",
    )


def run(args: argparse.Namespace) -> int:
    training = train(args.retrain, args.workers) if (args.train or args.retrain) else []
    if args.train_only:
        return 0
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    for name in names:
        if name not in VARIANTS:
            raise SystemExit(f"haptinet: unknown variant {name!r}; known: {', '.join(VARIANTS)}")
    if "shipped" not in names:
        raise SystemExit("haptinet: the ablation compares against 'shipped'; keep it")
    variants = [variant(n, args.models_dir) for n in names]
    from predictors.model_file import ModelFileError
    from predictors.registry import load_bundle

    for v in variants:
        if v.predictor == "ilmp":
            try:
                load_bundle(v.model_path)  # refuse a missing or bad model here, not per worker
            except (ModelFileError, FileNotFoundError, OSError) as exc:
                raise SystemExit(
                    f"haptinet: variant {v.name}: {exc} (make it with --train)"
                ) from None
    delays = [float(d) for d in args.delays_ms.split(",") if d.strip()]
    conds = conditions(delays, not args.no_intercity)
    from harness.parallel import run_parallel

    trials = run_parallel(
        trial, make_jobs(args, variants, conds), args.workers, "ablation", quiet=args.json
    )
    values = per_triad(trials, names, conds)
    slopes = triad_slopes(values, conds)
    result: dict[str, Any] = {
        "benchmark": "ablation",
        "command": "haptinet bench ablation "
        f"--population-seed {args.population_seed} --trajectory-seed {args.trajectory_seed} "
        f"--groups {args.groups} --seconds {args.seconds:g} --variants {','.join(names)} "
        f"--delays-ms {','.join(f'{c.delay_ms:g}' for c in conds if c.label.endswith('ms'))}"
        + (" --no-intercity" if args.no_intercity else ""),
        "options": {
            "population_seed": args.population_seed,
            "trajectory_seed": args.trajectory_seed,
            "groups": args.groups,
            "seconds": args.seconds,
            "workers": args.workers,
            "resistance_n": 10.0,
            "users": 3,
        },
        "variants": {
            v.name: {
                "description": DESCRIPTION[v.name],
                "predictor": v.predictor,
                "model": str(Path(v.model_path).relative_to(REPO))
                if v.model_path and Path(v.model_path).is_relative_to(REPO)
                else v.model_path
                or ("predictors/models/ilmp_default.npz" if v.predictor == "ilmp" else None),
                "options": None
                if v.options is None
                else {"guard": v.options.guard, "velocity_lag_s": v.options.velocity_lag_s},
            }
            for v in variants
        },
        "conditions": [[c.label, c.delay_ms] for c in conds],
        "definition": {
            "unit": "the triad (one value per triad, variant and condition)",
            "position_error_mm": "mean |copy − true| of the remote proxies over ordered pairs",
            "reversal_overshoot_mm": "mean excursion of the copy beyond the true motion's "
            "running extreme, 0.3 s after each turn",
            "force_ratio": "the triad's resultant force / its own at 0 ms (same variant)",
            "force_ratio_slope_per_10ms": "per triad: least-squares slope of (ratio − 1) vs "
            "delay/10 ms through (0, 0), constant delays ≤ 50 ms",
            "slope_per_10ms": "the same through the mean ratios (Fig. 3F's number)",
            "guard_saturated_rate": "packets whose prediction the guard clipped (guard off: "
            "would have clipped) / predictions",
            "fallback_rate": "fallbacks to CVMP / predictions (0 with the guard off)",
            "vs_shipped": "paired Wilcoxon signed-rank (a = shipped, b = variant) across "
            "triads; p_adjusted: Holm over the variants within a measure and condition",
            "paper_vs_cvmp": "paired Wilcoxon (a = cvmp, b = paper), unadjusted",
            "like_for_like": "paired Wilcoxon (a = shipped_retrained, b = no_force_input), "
            "unadjusted: the same data, only the force input differs",
        },
        "paper": PAPER,
        "per_triad": values,
        "force_ratio_slope_per_triad": slopes,
        "slope_per_10ms": slope_of_means(values, conds),
        "summary": summaries(values, slopes),
        "comparisons": compare(values, slopes),
        "training": training,
        "machine": machine_info(),
    }

    def table() -> None:
        print_table(result, names)

    publish(
        "ablation",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(result, path),
        table,
    )
    return 0
