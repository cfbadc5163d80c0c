"""Parameters of the simulated people — the one place they live (docs/design.md §4, the table).

Every number carries its source. "DESIGN" means the people table of docs/design.md §4, which
gathers them from the motor-control literature; "estimate" marks a number the table does not
give, chosen so the model behaves like the cited data, to be revised when real recordings exist.

:class:`PersonParams` is one person. The population tables (:data:`HEALTHY_RANGES`,
:data:`PATIENT_RANGES`) give the (low, nominal, high) each parameter is drawn from by
:mod:`devices.people.population`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final

KINDS: Final = ("healthy", "patient")
STRATEGIES: Final = ("assist", "follow", "oppose")


@dataclass(frozen=True)
class PersonParams:
    """One simulated person. Defaults are the healthy nominal adult, strategy ``assist``."""

    kind: str = "healthy"
    #: Cooperation strategy: goal integration (assist, default), weaker partner (follow),
    #: intermittent opposing force (oppose). DESIGN: Takagi 2017; Reed & Peshkin 2008; Fig. S5.
    strategy: str = "assist"

    # --- seeing and deciding -------------------------------------------------------------------
    #: Visuomotor delay. DESIGN: 120 ms healthy (80–200), 170 ms patient (120–300); Miall 2000.
    visual_delay_s: float = 0.120
    #: A correction starts when the perceived error exceeds this. DESIGN: 0.5 cm healthy, 1 cm
    #: patient; Miall, Weir & Stein 1993.
    dead_zone_m: float = 0.005
    #: Shortest time between two sub-movement onsets (psychological refractory period). DESIGN:
    #: ≈200 ms healthy (170–250), 300 ms patient (250–500); van de Kamp 2013.
    refractory_s: float = 0.200
    #: Decision time for an error of twice the dead zone; bigger errors trigger faster (evidence
    #: accumulation of |error| − dead zone). Estimate, set so tracking shows the DESIGN's ≈2
    #: sub-movements/s healthy, ≈1/s patient (Loram 2011) on the game's multi-sine.
    decision_time_s: float = 0.3
    #: Per-onset relative jitter (SD) of the refractory period. Estimate.
    refractory_jitter_frac: float = 0.10

    # --- sub-movements ---------------------------------------------------------------------------
    #: Nominal minimum-jerk sub-movement duration; each draws around it. DESIGN: 0.25–0.5 s healthy,
    #: 0.4–1 s patient; Flash & Hogan 1985; Rohrer 2002.
    submovement_duration_s: float = 0.35
    #: Per-sub-movement relative SD of the duration (clipped to ×[0.7, 1.4]). Estimate.
    submovement_duration_jitter_frac: float = 0.20
    #: Fraction of the seen target velocity the intent carries between corrections (intermittent
    #: control follows its open-loop prediction between triggers; Gawthrop, Loram et al. 2011).
    #: Below 1 so corrections remain; lower for patients, whose movements blend less (Rohrer 2002).
    #: Estimate.
    pursuit_gain: float = 0.8
    #: Per-sub-movement amplitude gain error (SD, relative). Brief: ±10–20 %; estimate.
    amplitude_gain_sd: float = 0.12

    # --- motor noise -----------------------------------------------------------------------------
    #: Signal-dependent noise SD = noise_const_n + noise_frac·|command|. DESIGN: 0.01 N +
    #: 3 % (1–5 %) healthy, 6 % (3–15 %) patient; Harris & Wolpert 1998; Hamilton 2004.
    noise_const_n: float = 0.01
    noise_frac: float = 0.03
    #: Muscle-force low-pass time constant of the noise (twitch/activation dynamics ~30–40 ms).
    #: Estimate from the brief.
    noise_tau_s: float = 0.035

    # --- strength and arm ------------------------------------------------------------------------
    #: Force saturation. DESIGN: ≈50 N healthy (30–100); patient 0.5× healthy (0.1–0.75), strength
    #: ratios 0.52–0.73 (Clin Rehabil 2004).
    max_force_n: float = 50.0
    #: Arm endpoint impedance at the handle. DESIGN: 1 kg / 7 N·s/m / 135 N/m relaxed, up to
    #: ≈500 N/m co-contracted (healthy); 1 kg / 10–30 / 200–400 (patient); van Beek 2015;
    #: McPherson 2018.
    hand_mass_kg: float = 1.0
    arm_damping_n_s_per_m: float = 7.0
    arm_stiffness_n_per_m: float = 135.0
    arm_stiffness_max_n_per_m: float = 500.0
    #: Baseline co-contraction 0..1 between relaxed and max stiffness (damping scales with √K).
    #: Estimate: holding a loaded handle, people co-contract a little.
    cocontraction: float = 0.10
    #: Velocity-dependent stretch reflex (spasticity): extra damping on the part of |v_d − v| above
    #: the threshold. DESIGN: patient "+ velocity-dependent reflex term" (McPherson 2018); values
    #: are estimates; 0 for healthy.
    reflex_damping_n_s_per_m: float = 0.0
    reflex_threshold_m_s: float = 0.05

    # --- internal model (feed-forward) -----------------------------------------------------------
    #: Mass the person's internal model accelerates with the intent (own hand + a typical handle).
    #: Estimate: hand 1 kg + robot ~0.5 kg (docs/design.md §4 simulated robot).
    internal_mass_kg: float = 1.5
    #: Time constant of the load adaptation (adaptive Coulomb estimate f̂·tanh(v_d/v0)): steady
    #: tracking error to ~0 within a couple of seconds. Estimate (brief).
    load_adapt_tau_s: float = 0.25
    load_adapt_v0_m_s: float = 0.01
    load_ff_init_n: float = 0.0
    #: Rate (1/s) at which the planned intent yields toward where the hand actually is: partners'
    #: pushes felt at the handle shift one's own plan (goal integration, Takagi 2017). Estimate.
    yield_rate_per_s: float = 6.0

    # --- tremor ----------------------------------------------------------------------------------
    #: Tremor frequency (0 = none) and hand-displacement-equivalent amplitude. DESIGN: negligible
    #: healthy; patient optional 2.5–5 Hz, 1–10 mm (lesional / Holmes tremor).
    tremor_hz: float = 0.0
    tremor_amplitude_m: float = 0.0

    # --- strategy modifiers ----------------------------------------------------------------------
    #: ``follow``: lower impedance and gain, larger dead zone, longer refractory — lets partners
    #: lead and corrects less often. Estimates after Takagi 2017 / Reed & Peshkin 2008.
    follow_impedance_scale: float = 0.5
    follow_gain_scale: float = 0.7
    follow_dead_zone_scale: float = 2.0
    follow_refractory_scale: float = 1.5
    follow_yield_rate_per_s: float = 15.0
    #: ``oppose``: every 2–5 s a 0.3–0.8 s burst against the current hand motion, with
    #: co-contraction. Paper Fig. S5 ("intermittently applying opposing forces"); timing and size
    #: are estimates.
    oppose_interval_min_s: float = 2.0
    oppose_interval_max_s: float = 5.0
    oppose_burst_min_s: float = 0.3
    oppose_burst_max_s: float = 0.8
    oppose_force_frac: float = 0.30
    #: Rise/fall time of a burst (raised-cosine edges around a plateau). Estimate.
    oppose_edge_s: float = 0.08
    oppose_v0_m_s: float = 0.01

    #: Where the person may aim the intent (the rail, docs/design.md §3).
    rail_half_m: float = 0.30

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        positive = (
            "dead_zone_m",
            "refractory_s",
            "submovement_duration_s",
            "noise_tau_s",
            "max_force_n",
            "hand_mass_kg",
            "arm_stiffness_n_per_m",
            "internal_mass_kg",
            "load_adapt_tau_s",
            "load_adapt_v0_m_s",
            "oppose_v0_m_s",
            "oppose_edge_s",
            "rail_half_m",
        )
        for name in positive:
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0, got {value}")
        non_negative = (
            "visual_delay_s",
            "decision_time_s",
            "refractory_jitter_frac",
            "submovement_duration_jitter_frac",
            "amplitude_gain_sd",
            "pursuit_gain",
            "noise_const_n",
            "noise_frac",
            "arm_damping_n_s_per_m",
            "reflex_damping_n_s_per_m",
            "reflex_threshold_m_s",
            "tremor_hz",
            "tremor_amplitude_m",
            "oppose_force_frac",
            "yield_rate_per_s",
            "follow_yield_rate_per_s",
        )
        for name in non_negative:
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {value}")
        if self.arm_stiffness_max_n_per_m < self.arm_stiffness_n_per_m:
            raise ValueError("arm_stiffness_max_n_per_m must be ≥ arm_stiffness_n_per_m")
        if not 0.0 <= self.cocontraction <= 1.0:
            raise ValueError(f"cocontraction must be in [0, 1], got {self.cocontraction}")
        if not 0.0 < self.oppose_interval_min_s <= self.oppose_interval_max_s:
            raise ValueError("need 0 < oppose_interval_min_s ≤ oppose_interval_max_s")
        if not 0.0 < self.oppose_burst_min_s <= self.oppose_burst_max_s:
            raise ValueError("need 0 < oppose_burst_min_s ≤ oppose_burst_max_s")

    def with_strategy(self, strategy: str) -> PersonParams:
        return replace(self, strategy=strategy)


HEALTHY_NOMINAL: Final = PersonParams()

PATIENT_NOMINAL: Final = PersonParams(
    kind="patient",
    visual_delay_s=0.170,  # DESIGN: 170 ms (120–300); Miall 2000
    dead_zone_m=0.010,  # DESIGN: 1 cm; Miall, Weir & Stein 1993
    refractory_s=0.300,  # DESIGN: 300 ms (250–500); van de Kamp 2013
    decision_time_s=0.5,  # estimate, see PersonParams.decision_time_s
    submovement_duration_s=0.60,  # DESIGN: 0.4–1 s, ≈1 per s, less blended; Rohrer 2002
    pursuit_gain=0.5,  # estimate: less blended (Rohrer 2002)
    amplitude_gain_sd=0.18,  # brief: ±10–20 %; patients at the upper end (estimate)
    noise_frac=0.06,  # DESIGN: 6 % (3–15 %); Hamilton 2004
    max_force_n=25.0,  # DESIGN: 0.5 × healthy 50 N (0.1–0.75)
    arm_damping_n_s_per_m=20.0,  # DESIGN: 10–30 N·s/m; McPherson 2018
    arm_stiffness_n_per_m=300.0,  # DESIGN: 200–400 N/m; McPherson 2018
    arm_stiffness_max_n_per_m=600.0,  # estimate: co-contraction doubles it
    cocontraction=0.10,  # estimate
    reflex_damping_n_s_per_m=10.0,  # DESIGN: velocity-dependent reflex term; value estimate
    load_adapt_tau_s=0.5,  # estimate: slower adaptation after stroke
    tremor_hz=0.0,  # DESIGN: tremor optional; sampled patients carry it with TREMOR_PROBABILITY
    tremor_amplitude_m=0.0,
)


@dataclass(frozen=True)
class ParamRange:
    """A triangular population distribution (low, nominal = mode, high) for one field."""

    low: float
    nominal: float
    high: float

    def __post_init__(self) -> None:
        if not self.low <= self.nominal <= self.high:
            raise ValueError(f"need low ≤ nominal ≤ high, got {self}")


#: Healthy adults: PersonParams field → (low, nominal, high).
HEALTHY_RANGES: Final[dict[str, ParamRange]] = {
    "visual_delay_s": ParamRange(0.080, 0.120, 0.200),  # DESIGN; Takagi 2017 used 80 ms; Miall 2000
    "dead_zone_m": ParamRange(0.003, 0.005, 0.008),  # DESIGN nominal 0.5 cm; range estimate
    "refractory_s": ParamRange(0.170, 0.200, 0.250),  # DESIGN; van de Kamp 2013
    "decision_time_s": ParamRange(0.20, 0.30, 0.45),  # estimate (see PersonParams)
    "submovement_duration_s": ParamRange(0.25, 0.35, 0.50),  # DESIGN 0.25–0.5 s; Flash & Hogan 1985
    "amplitude_gain_sd": ParamRange(0.10, 0.12, 0.20),  # brief ±10–20 %
    "noise_frac": ParamRange(0.01, 0.03, 0.05),  # DESIGN 3 % (1–5 %); Harris & Wolpert 1998
    "max_force_n": ParamRange(30.0, 50.0, 100.0),  # DESIGN ≈50 N (30–100)
    "hand_mass_kg": ParamRange(0.8, 1.0, 1.2),  # DESIGN 1 kg; range estimate
    "arm_damping_n_s_per_m": ParamRange(5.0, 7.0, 10.0),  # DESIGN 7; range estimate; van Beek 2015
    "arm_stiffness_n_per_m": ParamRange(100.0, 135.0, 200.0),  # DESIGN 135 relaxed; van Beek 2015
    "cocontraction": ParamRange(0.0, 0.10, 0.30),  # estimate
}

#: Post-stroke patients. ``max_force_n`` here is the *ratio* to a healthy draw (DESIGN: 0.5×).
PATIENT_RANGES: Final[dict[str, ParamRange]] = {
    "visual_delay_s": ParamRange(0.120, 0.170, 0.300),  # DESIGN; Miall 2000
    "dead_zone_m": ParamRange(0.006, 0.010, 0.015),  # DESIGN nominal 1 cm; range estimate
    "refractory_s": ParamRange(0.250, 0.300, 0.500),  # DESIGN; van de Kamp 2013
    "decision_time_s": ParamRange(0.30, 0.50, 0.80),  # estimate (see PersonParams)
    "submovement_duration_s": ParamRange(0.40, 0.60, 1.00),  # DESIGN 0.4–1 s; Rohrer 2002
    "amplitude_gain_sd": ParamRange(0.12, 0.18, 0.25),  # brief ±10–20 %, patients worse (estimate)
    "noise_frac": ParamRange(0.03, 0.06, 0.15),  # DESIGN 6 % (3–15 %); Hamilton 2004
    "max_force_n": ParamRange(0.10, 0.50, 0.75),  # DESIGN ratio; Clin Rehabil 2004: 0.52–0.73
    "hand_mass_kg": ParamRange(0.8, 1.0, 1.2),  # DESIGN 1 kg; range estimate
    "arm_damping_n_s_per_m": ParamRange(10.0, 20.0, 30.0),  # DESIGN 10–30; McPherson 2018
    "arm_stiffness_n_per_m": ParamRange(200.0, 300.0, 400.0),  # DESIGN 200–400; McPherson 2018
    "cocontraction": ParamRange(0.0, 0.10, 0.40),  # estimate
    "reflex_damping_n_s_per_m": ParamRange(0.0, 10.0, 25.0),  # DESIGN reflex term; estimate
}

#: Co-contracted stiffness ceiling as a multiple of the relaxed draw, capped at the DESIGN ≈500 N/m
#: for healthy; patients: estimate 2×.
HEALTHY_STIFFNESS_MAX_N_PER_M: Final = 500.0
PATIENT_STIFFNESS_MAX_FACTOR: Final = 2.0

#: Tremor in sampled patients. DESIGN: optional, 2.5–5 Hz, 1–10 mm. Prevalence is an estimate.
TREMOR_PROBABILITY: Final = 0.4
TREMOR_HZ_RANGE: Final = ParamRange(2.5, 3.5, 5.0)
TREMOR_AMPLITUDE_RANGE_M: Final = ParamRange(0.001, 0.003, 0.010)

#: Strategy assignment in a group (DESIGN: goal integration by default; some dyads specialise or
#: oppose; weaker partner tends to follow — Takagi 2017; Reed & Peshkin 2008; Melendez-Calderon
#: 2015). Probabilities per group, estimates.
GROUP_OPPOSE_PROBABILITY: Final = 0.25
HEALTHY_GROUP_FOLLOW_PROBABILITY: Final = 0.20
PATIENT_GROUP_WEAKEST_FOLLOWS_PROBABILITY: Final = 0.70
