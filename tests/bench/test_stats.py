"""bench.stats against hand computations, brute-force enumerations and textbook identities.

No expected value here comes from bench.stats itself: sums of squares, t, df and U are worked
out by hand (the arithmetic is in the comments), exact P values of the rank tests are found by
enumerating every sign assignment / every split of the ranks, and the t / F tail areas come
from scipy's distributions applied to the hand-computed statistics.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from scipy import stats as sps  # type: ignore[import-untyped]

from bench.stats import (
    Summary,
    bootstrap_ci,
    format_p,
    format_summary,
    holm,
    paired,
    posthoc,
    rm_anova,
    summarise,
    unpaired,
)


def _strict_json(obj: object) -> str:
    """JSON that refuses NaN / inf, as a result file must."""
    return json.dumps(obj, allow_nan=False)


# --------------------------------------------------------------------------- Holm


def test_holm_hand_worked_example() -> None:
    # sorted: 0.005×4 = 0.02, 0.01×3 = 0.03, 0.03×2 = 0.06, 0.04×1 = 0.04 → max(0.06, 0.04) = 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])


def test_holm_caps_at_one_keeps_order_and_handles_edges() -> None:
    # sorted: 0.2×3 = 0.6, 0.5×2 = 1.0, 0.6×1 = 0.6 → monotone max 1.0
    assert holm([0.6, 0.2, 0.5]) == pytest.approx([1.0, 0.6, 1.0])
    assert holm([0.04]) == pytest.approx([0.04])
    assert holm([]) == []
    # ties: both 0.01 × 2 = 0.02
    assert holm([0.01, 0.01]) == pytest.approx([0.02, 0.02])


@pytest.mark.parametrize("bad", [[0.1, float("nan")], [1.2], [-0.01]])
def test_holm_rejects_values_that_are_not_p(bad: list[float]) -> None:
    with pytest.raises(ValueError, match="between 0 and 1"):
        holm(bad)


# --------------------------------------------------------------------------- paired t


def test_paired_t_matches_hand_computation() -> None:
    a = [10.0, 12.0, 9.0, 11.0, 13.0]
    b = [12.0, 15.0, 10.0, 11.0, 16.0]
    # d = b − a = [2, 3, 1, 0, 3]; mean 9/5 = 1.8
    # deviations 0.2, 1.2, −0.8, −1.8, 1.2 → squares 0.04 + 1.44 + 0.64 + 3.24 + 1.44 = 6.8
    # var = 6.8/4 = 1.7, sd = √1.7; t = 1.8 / (√1.7/√5), df = 4
    sd = math.sqrt(1.7)
    t = 1.8 / (sd / math.sqrt(5))
    c = paired(a, b, ("pre", "post"), test="t")
    assert (c.a, c.b, c.n_a, c.n_b) == ("pre", "post", 5, 5)
    assert c.test == "paired t"
    assert c.statistic == pytest.approx(t, rel=1e-12)
    assert c.df == 4
    assert c.p == pytest.approx(2 * sps.t.sf(t, 4), rel=1e-10)
    assert c.effect_name == "Cohen's d_z"
    assert c.effect == pytest.approx(1.8 / sd, rel=1e-12)
    # mean a = 55/5 = 11, mean b = 64/5 = 12.8 → +1.8/11 = +16.36 %
    assert c.change_pct == pytest.approx(100 * 1.8 / 11)
    assert c.p_adjusted is None
    # swapping the conditions flips every sign but not P
    r = paired(b, a, test="t")
    assert r.statistic == pytest.approx(-t) and r.effect == pytest.approx(-1.8 / sd)
    assert r.p == pytest.approx(c.p)


# --------------------------------------------------------------------------- Wilcoxon


def _brute_force_signed_rank_p(ranks: list[float], w_plus_obs: float) -> float:
    """Two-sided exact P: the share of all 2^n sign assignments of the ranks whose W+ lies at
    least as far from its null mean n(n+1)/4 (= sum(ranks)/2) as the observed W+."""
    centre = sum(ranks) / 2
    obs = abs(w_plus_obs - centre)
    hits = 0
    total = 0
    for signs in itertools.product((False, True), repeat=len(ranks)):
        w = sum(r for r, s in zip(ranks, signs, strict=True) if s)
        hits += abs(w - centre) >= obs - 1e-9
        total += 1
    return hits / total


def test_wilcoxon_exact_p_equals_enumeration_of_all_sign_assignments() -> None:
    a = [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    d = [1.5, -0.3, 2.2, 4.1, 0.9, 3.3, -1.1, 2.8, 6.0]  # distinct |d|, none zero
    b = [x + y for x, y in zip(a, d, strict=True)]
    # ranks of |d|: 0.3→1, 0.9→2, 1.1→3, 1.5→4, 2.2→5, 2.8→6, 3.3→7, 4.1→8, 6.0→9
    # W− = 1 + 3 = 4, W+ = 45 − 4 = 41
    c = paired(a, b, test="wilcoxon")
    assert c.test == "Wilcoxon signed-rank"
    assert c.statistic == 4.0  # T = min(W+, W−)
    expected = _brute_force_signed_rank_p([float(r) for r in range(1, 10)], 41.0)
    assert c.p == pytest.approx(expected, rel=1e-9)
    # 2^9 = 512 assignments; W+ ≤ 4 or ≥ 41: W+ ∈ {0,1,2,3,4} has 1+1+1+2+2 = 7 subsets
    assert expected == pytest.approx(2 * 7 / 512)
    assert c.effect_name == "rank-biserial r"
    assert c.effect == pytest.approx((41 - 4) / 45)
    assert c.note is not None and "exact" in c.note


def test_wilcoxon_drops_zero_differences_and_handles_tied_ranks() -> None:
    # d = [0, 2, 2, −1, 3, 4, 4, 5]: the zero is dropped (Wilcoxon's convention) → n = 7
    # |d| sorted 1, 2, 2, 3, 4, 4, 5 → ranks 1, 2.5, 2.5, 4, 5.5, 5.5, 7; W− = 1, W+ = 27
    a = [10.0] * 8
    d = [0.0, 2.0, 2.0, -1.0, 3.0, 4.0, 4.0, 5.0]
    b = [10.0 + x for x in d]
    c = paired(a, b)
    assert c.n_a == 8
    assert c.statistic == 1.0
    ranks = [1.0, 2.5, 2.5, 4.0, 5.5, 5.5, 7.0]
    assert c.p == pytest.approx(_brute_force_signed_rank_p(ranks, 27.0), rel=1e-9)
    assert c.effect == pytest.approx((27 - 1) / 28)
    assert c.note is not None and "1 zero difference" in c.note


# --------------------------------------------------------------------------- unpaired


def _brute_force_mann_whitney_p(a: list[float], b: list[float]) -> tuple[float, float]:
    """U of b (pairs with b > a, ties ½) and the two-sided exact P from every split of the
    pooled values into groups of the observed sizes."""

    def u_of(xa: list[float], xb: list[float]) -> float:
        return sum(1.0 if y > x else 0.5 if y == x else 0.0 for x in xa for y in xb)

    pooled = a + b
    centre = len(a) * len(b) / 2
    u_obs = u_of(a, b)
    hits = total = 0
    for idx in itertools.combinations(range(len(pooled)), len(a)):
        ga = [pooled[i] for i in idx]
        gb = [pooled[i] for i in range(len(pooled)) if i not in idx]
        hits += abs(u_of(ga, gb) - centre) >= abs(u_obs - centre) - 1e-9
        total += 1
    return u_obs, hits / total


def test_mann_whitney_u_and_exact_p_by_counting() -> None:
    a = [1.0, 3.0, 5.0, 11.0]
    b = [2.0, 4.0, 6.0, 8.0, 9.0]
    # pairs with b > a: 2>1; 4>1,3; 6>1,3,5; 8>1,3,5; 9>1,3,5 → 1 + 2 + 3 + 3 + 3 = 12
    c = unpaired(a, b, ("solo", "coop"), test="mannwhitney")
    assert (c.n_a, c.n_b, c.test) == (4, 5, "Mann-Whitney U")
    assert c.statistic == 12.0
    u, p = _brute_force_mann_whitney_p(a, b)
    assert u == 12.0
    assert c.p == pytest.approx(p, rel=1e-9)
    # rank-biserial r = 2U/(n_a n_b) − 1 = 24/20 − 1 = 0.2
    assert c.effect_name == "rank-biserial r"
    assert c.effect == pytest.approx(0.2)
    assert c.note == "P exact"  # no ties and both groups ≤ 8


def test_mann_whitney_counts_ties_as_half() -> None:
    a = [1.0, 2.0, 3.0]
    b = [2.0, 3.0, 4.0, 5.0]
    # b=2: >1, =2 → 1.5; b=3: >1,2, =3 → 2.5; b=4: 3; b=5: 3 → U = 10
    c = unpaired(a, b)
    assert c.statistic == 10.0
    assert c.effect == pytest.approx(2 * 10 / 12 - 1)
    assert 0.0 < c.p <= 1.0
    assert c.note == "P normal approximation"  # ties: the exact table no longer applies


def test_welch_t_and_satterthwaite_df_by_formula() -> None:
    a = [1.0, 2.0, 3.0, 4.0]
    b = [2.0, 4.0, 6.0, 8.0, 10.0]
    # mean a 2.5, var a = (2.25 + 0.25 + 0.25 + 2.25)/3 = 5/3
    # mean b 6, var b = (16 + 4 + 0 + 4 + 16)/4 = 10
    va, vb, na, nb = 5 / 3, 10.0, 4, 5
    se2 = va / na + vb / nb
    t = (6.0 - 2.5) / math.sqrt(se2)
    df = se2**2 / ((va / na) ** 2 / (na - 1) + (vb / nb) ** 2 / (nb - 1))
    c = unpaired(a, b, test="welch")
    assert c.test == "Welch t"
    assert c.statistic == pytest.approx(t, rel=1e-12)
    assert c.df == pytest.approx(df, rel=1e-12)
    assert df == pytest.approx(5.5208, abs=1e-4)
    assert c.p == pytest.approx(2 * sps.t.sf(t, df), rel=1e-10)
    # Hedges' g: pooled SD √((3·5/3 + 4·10)/7) = √(45/7); d = 3.5/√(45/7);
    # J(7) = Γ(3.5) / (√3.5 · Γ(3)) (Hedges & Olkin 1985), ≈ 1 − 3/(4·7 − 1)
    d = 3.5 / math.sqrt(45 / 7)
    j = math.gamma(3.5) / (math.sqrt(3.5) * math.gamma(3.0))
    assert j == pytest.approx(1 - 3 / 27, abs=1e-3)
    assert c.effect_name == "Hedges' g"
    assert c.effect == pytest.approx(d * j, rel=1e-12)
    assert c.change_pct == pytest.approx(100 * 3.5 / 2.5)


# --------------------------------------------------------------------------- RM-ANOVA


DATA = {
    # subjects S1..S4 by index
    "c1": [3.0, 2.0, 4.0, 3.0],
    "c2": [5.0, 4.0, 6.0, 7.0],
    "c3": [7.0, 9.0, 8.0, 8.0],
}


def test_rm_anova_matches_hand_worked_table() -> None:
    # grand mean 66/12 = 5.5; condition means 3, 5.5, 8; subject means 5, 5, 6, 6
    # SS_cond = 4·((3−5.5)² + 0 + (8−5.5)²) = 4·12.5 = 50
    # SS_subj = 3·(0.5² · 4) = 3
    # SS_total: S1 6.25+0.25+2.25, S2 12.25+2.25+12.25, S3 2.25+0.25+6.25, S4 6.25+2.25+6.25
    #         = 8.75 + 26.75 + 8.75 + 14.75 = 59
    # SS_error = 59 − 50 − 3 = 6; df 2, 3, 6; F = (50/2)/(6/6) = 25
    r = rm_anova(DATA)
    assert r.conditions == ("c1", "c2", "c3")
    assert r.n_subjects == 4
    assert r.ss_conditions == pytest.approx(50.0)
    assert r.ss_subjects == pytest.approx(3.0)
    assert r.ss_total == pytest.approx(59.0)
    assert r.ss_error == pytest.approx(6.0)
    assert (r.df_conditions, r.df_subjects, r.df_error) == (2, 3, 6)
    assert r.f == pytest.approx(25.0)
    assert r.p == pytest.approx(sps.f.sf(25.0, 2, 6), rel=1e-10)
    assert r.partial_eta_sq == pytest.approx(50 / 56)
    out = _strict_json(r.to_json())
    assert '"f": 25.0' in out


def test_rm_anova_error_is_the_interaction_residual() -> None:
    # Independent route: SS_error = Σ (y_ij − ȳ_i. − ȳ_.j + ȳ)² on a random table.
    rng = np.random.default_rng(7)
    y = rng.normal(10, 2, size=(9, 4)) + rng.normal(0, 3, size=(9, 1))
    resid = y - y.mean(axis=1, keepdims=True) - y.mean(axis=0, keepdims=True) + y.mean()
    r = rm_anova({f"k{j}": list(y[:, j]) for j in range(4)})
    assert r.ss_error == pytest.approx(float((resid**2).sum()), rel=1e-10)
    assert r.df_error == 8 * 3


def test_rm_anova_with_two_conditions_is_the_paired_t_squared() -> None:
    # Textbook identity: with k = 2, F(1, n−1) = t², and the P values agree.
    a = [10.0, 12.0, 9.0, 11.0, 13.0]
    b = [12.0, 15.0, 10.0, 11.0, 16.0]
    t = 1.8 / (math.sqrt(1.7) / math.sqrt(5))  # worked out in test_paired_t_...
    r = rm_anova({"a": a, "b": b})
    assert r.f == pytest.approx(t**2, rel=1e-12)
    assert r.p == pytest.approx(2 * sps.t.sf(t, 4), rel=1e-10)
    assert r.gg_epsilon == pytest.approx(1.0)  # two conditions: sphericity holds trivially
    assert r.p_gg == pytest.approx(r.p)


def test_greenhouse_geisser_epsilon_matches_box_formula() -> None:
    # Box (1954) / Greenhouse & Geisser (1959) in terms of the covariance matrix S (k × k):
    # ε = k² (mean diag − mean all)² / ((k−1)(ΣΣ s_ij² − 2k Σ_i rowmean_i² + k² mean_all²))
    rng = np.random.default_rng(3)
    y = rng.normal(0, 1, size=(12, 4)) * np.array([1.0, 2.0, 0.5, 3.0])
    k = 4
    s = np.cov(y, rowvar=False)
    num = k**2 * (np.mean(np.diag(s)) - s.mean()) ** 2
    den = (k - 1) * ((s**2).sum() - 2 * k * (s.mean(axis=1) ** 2).sum() + k**2 * s.mean() ** 2)
    eps = float(num / den)
    r = rm_anova({f"k{j}": list(y[:, j]) for j in range(k)})
    assert r.gg_epsilon == pytest.approx(eps, rel=1e-10)
    assert 1 / (k - 1) <= r.gg_epsilon < 1.0
    assert r.p_gg == pytest.approx(sps.f.sf(r.f, eps * 3, eps * 33), rel=1e-9)
    assert r.p_gg >= r.p


def test_posthoc_pairs_are_paired_t_with_holm() -> None:
    # c2 − c1 = [2, 2, 2, 4]: mean 2.5, SS 0.75 + 2.25 = 3, sd 1 → t = 2.5/(1/2) = 5
    # c3 − c1 = [4, 7, 4, 5]: mean 5, SS 1 + 4 + 1 + 0 = 6, sd √2 → t = 5/(√2/2) = 5√2
    # c3 − c2 = [2, 5, 2, 1]: mean 2.5, SS 0.25 + 6.25 + 0.25 + 2.25 = 9, sd √3 → t = 5/√3
    ts = [5.0, 5 * math.sqrt(2), 5 / math.sqrt(3)]
    ps = [2 * sps.t.sf(t, 3) for t in ts]
    # Holm by hand: smallest p (c1 vs c3) ×3, then c1 vs c2 ×2, then c2 vs c3 ×1 (monotone)
    assert ps[1] < ps[0] < ps[2]
    adj13 = 3 * ps[1]
    adj12 = max(adj13, 2 * ps[0])
    adj23 = max(adj12, ps[2])
    res = posthoc(DATA, test="t")
    assert [(c.a, c.b) for c in res] == [("c1", "c2"), ("c1", "c3"), ("c2", "c3")]
    assert [c.statistic for c in res] == pytest.approx(ts, rel=1e-12)
    assert [c.p for c in res] == pytest.approx(ps, rel=1e-10)
    assert [c.p_adjusted for c in res] == pytest.approx([adj12, adj13, adj23], rel=1e-10)
    assert all(c.test == "RM-ANOVA post-hoc paired t, Holm" for c in res)
    _strict_json([c.to_json() for c in res])


def test_posthoc_wilcoxon_option_labels_and_adjusts() -> None:
    res = posthoc(DATA, test="wilcoxon")
    assert all(c.test == "RM-ANOVA post-hoc Wilcoxon signed-rank, Holm" for c in res)
    # every c2 − c1 difference is positive with n = 4: exact two-sided P = 2/2^4 = 0.125
    assert res[0].p == pytest.approx(0.125)
    assert all(c.p_adjusted is not None and c.p_adjusted >= c.p for c in res)


# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_ci_contains_mean_is_seeded_and_narrows_with_n() -> None:
    rng = np.random.default_rng(11)
    small = rng.normal(50, 10, size=12)
    large = rng.normal(50, 10, size=1200)
    s = summarise(small, seed=5)
    assert s.n == 12
    assert s.mean == pytest.approx(float(small.mean()))
    assert s.sd == pytest.approx(float(np.std(small, ddof=1)))
    assert s.ci95[0] < s.mean < s.ci95[1]
    assert summarise(small, seed=5) == s
    assert summarise(small, seed=6).ci95 != s.ci95
    big = summarise(large)
    assert big.ci95[0] < big.mean < big.ci95[1]
    assert big.ci95[1] - big.ci95[0] < (s.ci95[1] - s.ci95[0]) / 3
    # large n: the percentile CI approaches mean ± 1.96 · SD/√n (central limit theorem)
    normal_width = 2 * 1.959964 * big.sd / math.sqrt(big.n)
    assert big.ci95[1] - big.ci95[0] == pytest.approx(normal_width, rel=0.05)


def test_bootstrap_of_constant_values_is_a_point() -> None:
    assert bootstrap_ci([4.0, 4.0, 4.0]) == (4.0, 4.0)


# --------------------------------------------------------------------------- formatting


@pytest.mark.parametrize(
    ("p", "text"),
    [
        (0.032, "P = 0.032"),
        (0.0004, "P < 0.001"),
        (0.001, "P = 0.001"),
        (0.41, "P = 0.41"),
        (0.05, "P = 0.05"),
        (1.0, "P = 1.00"),
    ],
)
def test_format_p_like_a_paper(p: float, text: str) -> None:
    assert format_p(p) == text


def test_format_p_rejects_non_probabilities() -> None:
    for bad in (float("nan"), 1.5, -0.1):
        with pytest.raises(ValueError, match="between 0 and 1"):
            format_p(bad)


def test_format_summary_mean_plus_minus_sd() -> None:
    s = Summary(n=3, mean=12.3, sd=1.049, ci95=(11.0, 13.5))
    assert format_summary(s) == "12.30 ± 1.05"
    assert format_summary(s, digits=1) == "12.3 ± 1.0"
    assert _strict_json(s.to_json()) == '{"n": 3, "mean": 12.3, "sd": 1.049, "ci95": [11.0, 13.5]}'


# --------------------------------------------------------------------------- degenerate input


def test_all_zero_differences_give_p_one_with_a_reason() -> None:
    x = [1.0, 2.0, 3.0]
    for test in ("wilcoxon", "t"):
        c = paired(x, x, test=test)
        assert c.p == 1.0 and c.statistic == 0.0 and c.effect == 0.0
        assert c.note == "every difference is zero"
        _strict_json(c.to_json())


def test_constant_nonzero_difference_makes_paired_t_refuse_but_wilcoxon_answer() -> None:
    a = [1.0, 2.0, 3.0, 4.0]
    b = [2.0, 3.0, 4.0, 5.0]
    with pytest.raises(ValueError, match="SD of the differences is 0"):
        paired(a, b, test="t")
    c = paired(a, b, test="wilcoxon")
    # all four differences positive and tied: the sign-flip null gives P = 2/16
    assert c.p == pytest.approx(0.125)


def test_identical_groups_give_p_one_for_unpaired_tests() -> None:
    for test in ("mannwhitney", "welch"):
        c = unpaired([2.0, 2.0, 2.0], [2.0, 2.0], test=test)
        assert c.p == 1.0 and c.effect == 0.0
        assert c.note == "every value in both groups is equal"
        _strict_json(c.to_json())
    with pytest.raises(ValueError, match="t is infinite"):
        unpaired([1.0, 1.0], [2.0, 2.0], test="welch")


def test_zero_baseline_mean_gives_no_change_pct() -> None:
    c = unpaired([-1.0, 1.0], [1.0, 3.0], test="welch")
    assert c.change_pct is None
    _strict_json(c.to_json())


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: summarise([1.0]), "at least 2 values, got 1"),
        (lambda: summarise([]), "at least 2 values, got 0"),
        (lambda: summarise([1.0, float("nan"), 2.0]), "NaN or infinite"),
        (lambda: paired([1.0, 2.0, 3.0], [1.0, 2.0]), "paired tests need one value per subject"),
        (lambda: paired([1.0], [2.0]), "at least 2 values"),
        (lambda: paired([1.0, 2.0], [1.0, 2.0], test="sign"), "test must be one of"),  # type: ignore[arg-type]
        (lambda: unpaired([1.0, 2.0], [float("inf"), 2.0]), "NaN or infinite"),
        (lambda: unpaired([1.0], [1.0, 2.0], test="welch"), "at least 2 values"),
        (lambda: rm_anova({"only": [1.0, 2.0]}), "at least 2 conditions"),
        (lambda: rm_anova({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0]}), "sizes differ"),
        (lambda: posthoc({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0]}), "sizes differ"),
        (lambda: rm_anova({"a": [1.0, 2.0], "b": [2.0, 3.0]}), "F is infinite"),
    ],
)
def test_degenerate_input_raises_a_sentence(call: object, message: str) -> None:
    assert callable(call)
    with pytest.raises(ValueError, match=message):
        call()


def test_rm_anova_without_any_variation_gives_p_one() -> None:
    r = rm_anova({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0, 3.0]})
    assert r.f == 0.0 and r.p == 1.0 and r.p_gg == 1.0
    assert r.note == "no variation between conditions"
    _strict_json(r.to_json())


def test_significance_marks_follow_the_papers_thresholds() -> None:
    from bench.stats import stars

    # The paper's legend: ns P ≥ 0.05; * P < 0.05; ** P < 0.01; *** P < 0.001.
    assert [stars(p) for p in (0.2, 0.05, 0.0499, 0.01, 0.0099, 0.001, 0.0009)] == [
        "ns", "ns", "*", "*", "**", "**", "***",
    ]  # fmt: skip
    assert stars(None) == "?"
