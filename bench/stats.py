"""Statistics for the cohort benchmarks: summaries, paired / unpaired tests, RM-ANOVA, Holm.

Every benchmark table reports n, mean ± SD, the test used and P, the way the paper does; this
module computes those numbers once, on :mod:`scipy.stats`, so the benchmarks do not each grow
their own. What is here:

- :func:`summarise` — n, mean, SD (ddof = 1) and a seeded bootstrap percentile 95 % CI of the mean.
- :func:`paired` — Wilcoxon signed-rank or paired t on the same subjects in two conditions.
- :func:`unpaired` — Mann-Whitney U or Welch's t on two groups of different subjects
  (e.g. a Solo group and a Co-op group of patients).
- :func:`rm_anova` — one-way within-subjects ANOVA from sums of squares (with the
  Greenhouse-Geisser epsilon), and :func:`posthoc` — all pairs, Holm-corrected (:func:`holm`).
- :func:`format_p`, :func:`format_summary` — the strings a table prints.

Sign convention: every statistic, effect size and ``change_pct`` is *b relative to a* (positive
means b is larger), so "a" is the baseline (Solo, NMP, ...) and "b" the condition under test.

Degenerate input never reaches scipy: fewer than 2 values, NaN / inf, or unequal paired lengths
raise :class:`ValueError` with a sentence; no variation at all (every difference zero, every
value equal) gives ``p = 1.0`` with the reason in ``note``; a result that would be infinite (a
t test whose differences are all the same non-zero value) raises :class:`ValueError`. Nothing
returns NaN or inf, so every ``to_json()`` is valid JSON.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy import special, stats  # type: ignore[import-untyped]

FloatArray = npt.NDArray[np.float64]

PAIRED_TESTS = {"wilcoxon": "Wilcoxon signed-rank", "t": "paired t"}
UNPAIRED_TESTS = {"mannwhitney": "Mann-Whitney U", "welch": "Welch t"}


# --------------------------------------------------------------------------- input checks


def _values(values: Sequence[float] | FloatArray, what: str, minimum: int = 2) -> FloatArray:
    """``values`` as a 1-D float array, or a ValueError that says what is wrong with it."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: values must be numbers ({exc}).") from exc
    if arr.ndim != 1:
        raise ValueError(f"{what}: expected a flat sequence of numbers, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"{what}: {bad} value(s) are NaN or infinite; drop or fix them first.")
    if arr.size < minimum:
        raise ValueError(f"{what}: needs at least {minimum} values, got {arr.size}.")
    return arr


def _change_pct(mean_a: float, mean_b: float) -> float | None:
    """Mean of b relative to mean of a, in %; None when a's mean is 0 (no baseline to divide by)."""
    if mean_a == 0.0:
        return None
    return 100.0 * (mean_b - mean_a) / abs(mean_a)


# --------------------------------------------------------------------------- summary


@dataclass(frozen=True)
class Summary:
    """n, mean, SD (ddof = 1) and the bootstrap percentile 95 % CI of the mean."""

    n: int
    mean: float
    sd: float
    ci95: tuple[float, float]

    def to_json(self) -> dict[str, Any]:
        return {"n": self.n, "mean": self.mean, "sd": self.sd, "ci95": list(self.ci95)}


def bootstrap_ci(
    values: Sequence[float] | FloatArray,
    seed: int = 0,
    resamples: int = 10_000,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (Efron & Tibshirani 1993, ch. 13), seeded.

    Resamples are drawn in blocks so that memory stays small for long series.
    """
    x = _values(values, "bootstrap_ci", minimum=2)
    if resamples < 100:
        raise ValueError(f"bootstrap_ci: use at least 100 resamples, got {resamples}.")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap_ci: level must be between 0 and 1, got {level}.")
    rng = np.random.default_rng(seed)
    means = np.empty(resamples, dtype=np.float64)
    block = max(1, 2_000_000 // x.size)
    for start in range(0, resamples, block):
        stop = min(resamples, start + block)
        idx = rng.integers(0, x.size, size=(stop - start, x.size))
        means[start:stop] = x[idx].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [tail, 100.0 - tail])
    return float(lo), float(hi)


def summarise(
    values: Sequence[float] | FloatArray, seed: int = 0, resamples: int = 10_000
) -> Summary:
    """n, mean, SD and bootstrap 95 % CI; ValueError for fewer than 2 values (no SD) or NaN."""
    x = _values(values, "summarise", minimum=2)
    return Summary(
        n=int(x.size),
        mean=float(x.mean()),
        sd=float(x.std(ddof=1)),
        ci95=bootstrap_ci(x, seed=seed, resamples=resamples),
    )


# --------------------------------------------------------------------------- comparisons


@dataclass(frozen=True)
class Comparison:
    """One two-condition test, as a table row needs it.

    ``statistic`` is t (b − a), the Wilcoxon T = min(W+, W−), or Mann-Whitney U of b (pairs with
    b > a, ties counting ½); ``df`` is set for t tests only. ``effect`` is positive when b is
    larger. ``p_adjusted`` is set by :func:`posthoc` (Holm); ``note`` says why a result is
    degenerate (e.g. every difference zero) or how P was computed. ``change_pct`` is
    100 (mean_b − mean_a) / |mean_a|, None when mean_a is 0.
    """

    a: str
    b: str
    n_a: int
    n_b: int
    test: str
    statistic: float
    p: float
    p_adjusted: float | None
    effect: float
    effect_name: str
    change_pct: float | None
    df: float | None = None
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def paired(
    a: Sequence[float] | FloatArray,
    b: Sequence[float] | FloatArray,
    names: tuple[str, str] = ("a", "b"),
    test: Literal["wilcoxon", "t"] = "wilcoxon",
) -> Comparison:
    """Paired comparison of b against a (same subjects, aligned by index).

    ``"t"``: paired t = mean(d) / (SD(d)/√n), d = b − a, df = n − 1; effect Cohen's d_z =
    mean(d)/SD(d) (Cohen 1988; Lakens 2013). ``"wilcoxon"``: signed-rank test, zero differences
    dropped (Wilcoxon 1945; scipy ``zero_method="wilcox"``), P exact for n ≤ 50 without ties
    (scipy ``method="auto"``; exhaustive permutation with ties for n ≤ 13); effect the
    matched-pairs rank-biserial r = (W+ − W−)/(W+ + W−) (Kerby 2014).
    """
    if test not in PAIRED_TESTS:
        raise ValueError(f"paired: test must be one of {sorted(PAIRED_TESTS)}, got {test!r}.")
    x = _values(a, f"paired ({names[0]})")
    y = _values(b, f"paired ({names[1]})")
    if x.size != y.size:
        raise ValueError(
            f"paired: {names[0]} has {x.size} values and {names[1]} {y.size}; paired tests "
            "need one value per subject in each condition."
        )
    n = int(x.size)
    d = y - x
    change = _change_pct(float(x.mean()), float(y.mean()))
    row = functools.partial(
        Comparison, a=names[0], b=names[1], n_a=n, n_b=n, p_adjusted=None, change_pct=change
    )
    if test == "t":
        sd_d = float(d.std(ddof=1))
        mean_d = float(d.mean())
        if sd_d == 0.0:
            if mean_d == 0.0:
                return row(
                    test=PAIRED_TESTS[test],
                    statistic=0.0,
                    p=1.0,
                    effect=0.0,
                    effect_name="Cohen's d_z",
                    df=float(n - 1),
                    note="every difference is zero",
                )
            raise ValueError(
                f"paired t: every difference {names[1]} − {names[0]} is {mean_d:g}, so the "
                "SD of the differences is 0 and t is infinite; report the difference itself "
                "or use the Wilcoxon test."
            )
        res = stats.ttest_rel(y, x)
        return row(
            test=PAIRED_TESTS[test],
            statistic=float(res.statistic),
            p=float(res.pvalue),
            effect=mean_d / sd_d,
            effect_name="Cohen's d_z",
            df=float(n - 1),
        )

    nonzero = d[d != 0.0]
    dropped = n - int(nonzero.size)
    if nonzero.size == 0:
        return row(
            test=PAIRED_TESTS[test],
            statistic=0.0,
            p=1.0,
            effect=0.0,
            effect_name="rank-biserial r",
            note="every difference is zero",
        )
    ranks = stats.rankdata(np.abs(nonzero))
    w_plus = float(ranks[nonzero > 0].sum())
    w_minus = float(ranks[nonzero < 0].sum())
    res = stats.wilcoxon(nonzero, zero_method="wilcox", method="auto")
    ties = bool(np.unique(np.abs(nonzero)).size < nonzero.size)
    if nonzero.size > 50:
        how = "normal approximation"
    elif ties:
        how = "exhaustive permutation (ties)" if nonzero.size <= 13 else "normal approximation"
    else:
        how = "exact"
    note = f"P {how}"
    if dropped:
        note += f"; {dropped} zero difference(s) dropped"
    return row(
        test=PAIRED_TESTS[test],
        statistic=float(res.statistic),
        p=min(1.0, float(res.pvalue)),
        effect=(w_plus - w_minus) / (w_plus + w_minus),
        effect_name="rank-biserial r",
        note=note,
    )


def hedges_g(a: FloatArray, b: FloatArray) -> float:
    """Hedges' g of b − a: Cohen's d on the pooled SD times the exact small-sample factor
    J(df) = Γ(df/2) / (√(df/2) Γ((df−1)/2)), df = n_a + n_b − 2 (Hedges & Olkin 1985, ch. 5).
    """
    na, nb = a.size, b.size
    df = na + nb - 2
    pooled = math.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / df)
    d = float(b.mean() - a.mean()) / pooled
    j = math.exp(special.gammaln(df / 2) - special.gammaln((df - 1) / 2)) / math.sqrt(df / 2)
    return d * j


def unpaired(
    a: Sequence[float] | FloatArray,
    b: Sequence[float] | FloatArray,
    names: tuple[str, str] = ("a", "b"),
    test: Literal["mannwhitney", "welch"] = "mannwhitney",
) -> Comparison:
    """Two independent groups (different subjects, sizes may differ), b against a.

    ``"welch"``: t = (mean_b − mean_a)/√(s_a²/n_a + s_b²/n_b) with the Welch–Satterthwaite df
    (Welch 1947); effect Hedges' g (:func:`hedges_g`). ``"mannwhitney"``: U of b = pairs with
    b > a (+½ per tie), two-sided P (scipy ``method="auto"``: exact for small samples without
    ties, else normal with tie correction and continuity correction); effect the rank-biserial
    r = 2U/(n_a n_b) − 1 (Kerby 2014).
    """
    if test not in UNPAIRED_TESTS:
        raise ValueError(f"unpaired: test must be one of {sorted(UNPAIRED_TESTS)}, got {test!r}.")
    x = _values(a, f"unpaired ({names[0]})")
    y = _values(b, f"unpaired ({names[1]})")
    na, nb = int(x.size), int(y.size)
    change = _change_pct(float(x.mean()), float(y.mean()))
    row = functools.partial(
        Comparison, a=names[0], b=names[1], n_a=na, n_b=nb, p_adjusted=None, change_pct=change
    )
    if test == "welch":
        va, vb = float(x.var(ddof=1)), float(y.var(ddof=1))
        if va == 0.0 and vb == 0.0:
            if float(x.mean()) == float(y.mean()):
                return row(
                    test=UNPAIRED_TESTS[test],
                    statistic=0.0,
                    p=1.0,
                    effect=0.0,
                    effect_name="Hedges' g",
                    df=None,
                    note="every value in both groups is equal",
                )
            raise ValueError(
                f"Welch t: {names[0]} and {names[1]} each have no spread but different "
                "values, so t is infinite; report the difference itself."
            )
        res = stats.ttest_ind(y, x, equal_var=False)
        return row(
            test=UNPAIRED_TESTS[test],
            statistic=float(res.statistic),
            p=float(res.pvalue),
            effect=hedges_g(x, y),
            effect_name="Hedges' g",
            df=float(res.df),
        )

    if np.unique(np.concatenate([x, y])).size == 1:
        return row(
            test=UNPAIRED_TESTS[test],
            statistic=na * nb / 2.0,
            p=1.0,
            effect=0.0,
            effect_name="rank-biserial r",
            note="every value in both groups is equal",
        )
    res = stats.mannwhitneyu(y, x, alternative="two-sided", method="auto")
    u_b = float(res.statistic)
    ties = bool(np.unique(np.concatenate([x, y])).size < na + nb)
    how = "exact" if min(na, nb) <= 8 and not ties else "normal approximation"
    return row(
        test=UNPAIRED_TESTS[test],
        statistic=u_b,
        p=min(1.0, float(res.pvalue)),
        effect=2.0 * u_b / (na * nb) - 1.0,
        effect_name="rank-biserial r",
        note=f"P {how}",
    )


# --------------------------------------------------------------------------- multiple tests


def holm(ps: Sequence[float]) -> list[float]:
    """Holm step-down adjusted P values, in the input order (Holm 1979).

    Sorted ascending p_(1) ≤ … ≤ p_(m): adj_(i) = max_{j ≤ i} min(1, (m − j + 1) p_(j)).
    """
    arr = np.asarray(ps, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"holm: expected a flat sequence of P values, got shape {arr.shape}.")
    if arr.size and (not np.all(np.isfinite(arr)) or arr.min() < 0.0 or arr.max() > 1.0):
        raise ValueError("holm: every P value must be a number between 0 and 1.")
    m = arr.size
    order = np.argsort(arr, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * arr[order])
    adjusted = np.empty(m, dtype=np.float64)
    adjusted[order] = np.maximum.accumulate(scaled)
    return [float(p) for p in adjusted]


# --------------------------------------------------------------------------- RM-ANOVA


@dataclass(frozen=True)
class AnovaResult:
    """One-way within-subjects ANOVA table (subjects × conditions, one value per cell).

    ``gg_epsilon`` is the Greenhouse-Geisser sphericity estimate (1/(k−1) ≤ ε ≤ 1, exactly 1 for
    two conditions) and ``p_gg`` the P with both dfs multiplied by it; ``note`` says why a
    result is degenerate.
    """

    conditions: tuple[str, ...]
    n_subjects: int
    ss_conditions: float
    ss_subjects: float
    ss_error: float
    ss_total: float
    df_conditions: int
    df_subjects: int
    df_error: int
    f: float
    p: float
    partial_eta_sq: float
    gg_epsilon: float
    p_gg: float
    note: str | None = None

    @property
    def test(self) -> str:
        return "one-way repeated-measures ANOVA"

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["conditions"] = list(self.conditions)
        out["test"] = self.test
        return out


def _matrix(data: Mapping[str, Sequence[float] | FloatArray], what: str) -> FloatArray:
    """Subjects × conditions matrix from ``{condition: values by subject}``, checked."""
    if len(data) < 2:
        raise ValueError(f"{what}: needs at least 2 conditions, got {len(data)}.")
    cols = [_values(v, f"{what} ({name})") for name, v in data.items()]
    sizes = {name: c.size for name, c in zip(data, cols, strict=True)}
    if len(set(sizes.values())) != 1:
        raise ValueError(
            f"{what}: every condition needs one value per subject, but the sizes differ: {sizes}."
        )
    return np.column_stack(cols)


def rm_anova(data: Mapping[str, Sequence[float] | FloatArray]) -> AnovaResult:
    """One-way repeated-measures ANOVA; conditions are keys, subjects aligned by index.

    Partition of sums of squares (e.g. Maxwell & Delaney, *Designing Experiments and Analyzing
    Data*, ch. 11): SS_total = SS_conditions + SS_subjects + SS_error, with
    SS_conditions = n Σ_j (ȳ_.j − ȳ)², SS_subjects = k Σ_i (ȳ_i. − ȳ)²; df k − 1, n − 1,
    (n − 1)(k − 1); F = MS_conditions / MS_error; partial η² = SS_cond / (SS_cond + SS_error).
    """
    y = _matrix(data, "rm_anova")
    n, k = y.shape
    grand = float(y.mean())
    ss_total = float(((y - grand) ** 2).sum())
    ss_cond = float(n * ((y.mean(axis=0) - grand) ** 2).sum())
    ss_subj = float(k * ((y.mean(axis=1) - grand) ** 2).sum())
    ss_err = max(0.0, ss_total - ss_cond - ss_subj)
    df_c, df_s, df_e = k - 1, n - 1, (n - 1) * (k - 1)
    eps = greenhouse_geisser(y)
    table = functools.partial(
        AnovaResult,
        conditions=tuple(data),
        n_subjects=n,
        ss_conditions=ss_cond,
        ss_subjects=ss_subj,
        ss_error=ss_err,
        ss_total=ss_total,
        df_conditions=df_c,
        df_subjects=df_s,
        df_error=df_e,
        gg_epsilon=eps,
    )
    # Relative tolerance: an "exact" fit leaves rounding residue of order 1e-16 × SS_total.
    if ss_err <= 1e-12 * max(ss_total, 1e-300):
        if ss_cond <= 1e-12 * max(ss_total, 1e-300):
            return table(
                f=0.0,
                p=1.0,
                partial_eta_sq=0.0,
                p_gg=1.0,
                note="no variation between conditions",
            )
        raise ValueError(
            "rm_anova: the residual (subject × condition) variation is 0, so F is infinite; "
            "every subject differs between conditions by exactly the same amounts."
        )
    f = (ss_cond / df_c) / (ss_err / df_e)
    return table(
        f=f,
        p=float(stats.f.sf(f, df_c, df_e)),
        partial_eta_sq=ss_cond / (ss_cond + ss_err),
        p_gg=float(stats.f.sf(f, eps * df_c, eps * df_e)),
    )


def greenhouse_geisser(y: FloatArray) -> float:
    """Greenhouse-Geisser ε of a subjects × conditions matrix (Greenhouse & Geisser 1959).

    ε = tr(S̃)² / ((k − 1) tr(S̃²)), S̃ the double-centred covariance matrix of the conditions;
    1.0 when the conditions' covariance is zero (nothing to correct).
    """
    k = y.shape[1]
    s = np.cov(y, rowvar=False, ddof=1)
    centre = np.eye(k) - np.full((k, k), 1.0 / k)
    sc = centre @ s @ centre
    denom = float((k - 1) * np.trace(sc @ sc))
    if denom <= 0.0:
        return 1.0
    return float(min(1.0, np.trace(sc) ** 2 / denom))


def posthoc(
    data: Mapping[str, Sequence[float] | FloatArray],
    test: Literal["t", "wilcoxon"] = "t",
) -> list[Comparison]:
    """Every pair of conditions (in key order: first vs second, first vs third, …), paired
    tests with Holm-adjusted P in ``p_adjusted``."""
    _matrix(data, "posthoc")  # same checks as rm_anova, before any test runs
    names = list(data)
    raw = [paired(data[a], data[b], (a, b), test) for a, b in itertools.combinations(names, 2)]
    adjusted = holm([c.p for c in raw])
    label = f"{'RM-ANOVA post-hoc ' if len(names) > 2 else ''}{PAIRED_TESTS[test]}, Holm"
    return [replace(c, p_adjusted=p, test=label) for c, p in zip(raw, adjusted, strict=True)]


# --------------------------------------------------------------------------- formatting


def stars(p: float | None) -> str:
    """The paper's significance marks: ns for P ≥ 0.05, * < 0.05, ** < 0.01, *** < 0.001
    ("?" when there is no P)."""
    if p is None:
        return "?"
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "ns"


def format_p(p: float, threshold: float = 0.001) -> str:
    """P the way papers print it: "P < 0.001" below the threshold, else three decimals with
    trailing zeros trimmed to two ("P = 0.032", "P = 0.41", "P = 1.00")."""
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"format_p: P must be a number between 0 and 1, got {p!r}.")
    if p < threshold:
        return f"P < {threshold:g}"
    text = f"{p:.3f}"
    if text.endswith("0"):
        text = text[:-1]
    return f"P = {text}"


def format_summary(s: Summary, digits: int = 2) -> str:
    """ "mean ± SD" with ``digits`` decimals, e.g. "12.30 ± 1.05"."""
    return f"{s.mean:.{digits}f} ± {s.sd:.{digits}f}"
