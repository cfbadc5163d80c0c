"""A room's settings: what a therapist chooses when creating a room, validated in one place.

Built from the JSON the API receives (:meth:`RoomConfig.from_json`) and stored with the room; every
error names the field and what would be accepted.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from game.conditions import Condition
from game.latency import LinkProfile, parse_profile
from game.passivity import ROOM_CHANNELS, RoomChannel
from predictors.registry import PREDICTORS

DropPolicy = Literal["continue", "pause"]
#: How a room's remote couplings are kept stable under delay (docs/design.md §3.2–3.3): the
#: game's one list (game.passivity), which the start message and the records carry too.
CHANNELS = ROOM_CHANNELS
#: Up to six terminals share a box (eq. 2–3 normalise by n − 1; bench/README.md, n = 6).
MAX_USERS = 6


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class Phase:
    """One phase of a session plan (the paper's protocol, Fig. 4C: baseline → training →
    post-test). In a solo phase of a multi-terminal room every terminal plays its own game."""

    name: str
    condition: Condition
    #: Complete trials the phase needs; 0 = no limit (only for the last phase).
    trials: int

    def to_json(self) -> dict[str, Any]:
        return {"phase": self.name, "condition": self.condition.value, "trials": self.trials}


@dataclass(frozen=True)
class RoomConfig:
    name: str = "room"
    users: int = 3
    condition: Condition = Condition.HAPTIC
    resistance_n: float = 10.0
    predictor: str = "ilmp"
    #: The link profile of every directed terminal-to-terminal link (parse_profile text).
    latency: str = "0ms"
    #: Per-pair overrides "i-j=profile" (both directions), e.g. the paper's intercity triad.
    pair_latency: tuple[tuple[int, int, str], ...] = ()
    seconds: float = 20.0
    #: Trials to run; 0 means no limit (the demo's loop).
    trials: int = 0
    countdown_s: float = 3.0
    #: Rest between trials while the plan runs by itself.
    rest_s: float = 2.0
    #: Run the plan by itself as soon as every terminal is present (the demo); otherwise it runs
    #: from the therapist's Start (Next runs one trial).
    autostart: bool = False
    #: While the plan runs by itself, hold before each new phase until Start is pressed again
    #: (the therapist talks to the patients between baseline, training and the final test).
    pause_between_phases: bool = False
    #: A dropped terminal mid-trial: the trial goes on with its partners fading it out
    #: ("continue"), or it ends as "paused" and the room waits for the terminal ("pause").
    on_drop: DropPolicy = "continue"
    reconnect_window_s: float = 30.0
    trajectory: str = "multisine"
    #: Trial k (1-based) uses target seed ``seed + k − 1``: trials differ, rooms are reproducible.
    seed: int = 1
    token_ttl_s: float = 12 * 3600.0
    #: Patient code per slot ("" = none); pseudonymous codes only.
    patients: tuple[str, ...] = field(default_factory=tuple)
    #: The session plan; empty = one phase "training" with ``condition`` and ``trials``.
    plan: tuple[Phase, ...] = ()
    #: The remote couplings under delay: "gain" = the delay gain schedule (docs/design.md §3.2:
    #: partners' terms turned down by (50 ms/t_d)² beyond 50 ms), "passivity" = the paper's gains
    #: with each partner's proxy term held passive by the time-domain passivity layer (§3.3).
    #: A room whose terminals do not all speak wire protocol 2 runs "gain" (server.room decides).
    channel: RoomChannel = "gain"
    #: The perceptual deadband on the terminals' state stream (§3.4): a state is sent only when
    #: a partner could feel its absence (fewer packets). A room whose terminals do not all speak
    #: wire protocol 2 runs without it (server.room decides).
    deadband: bool = False

    def __post_init__(self) -> None:
        _require(isinstance(self.name, str) and 0 < len(self.name) <= 80, "name", "1–80 characters")
        _require(
            type(self.users) is int and 1 <= self.users <= MAX_USERS, "users", f"1–{MAX_USERS}"
        )
        _finite(self.resistance_n, "resistance_n", 0.0, 60.0)
        _require(self.predictor in PREDICTORS, "predictor", " | ".join(sorted(PREDICTORS)))
        for text in (self.latency, *(p for _, _, p in self.pair_latency)):
            try:
                parse_profile(text)
            except ValueError as exc:
                raise ConfigError(f"latency: {exc}") from None
        for i, j, _ in self.pair_latency:
            _require(
                0 <= i < self.users and 0 <= j < self.users and i != j,
                "pair_latency",
                "pairs of distinct slots",
            )
        _finite(self.seconds, "seconds", 2.0, 600.0)
        _require(type(self.trials) is int and 0 <= self.trials <= 1000, "trials", "0–1000")
        _finite(self.countdown_s, "countdown_s", 0.0, 30.0)
        _finite(self.rest_s, "rest_s", 0.0, 600.0)
        _require(isinstance(self.autostart, bool), "autostart", "true or false")
        _require(
            isinstance(self.pause_between_phases, bool), "pause_between_phases", "true or false"
        )
        _require(self.on_drop in ("continue", "pause"), "on_drop", "continue | pause")
        _finite(self.reconnect_window_s, "reconnect_window_s", 0.0, 3600.0)
        _require(self.trajectory in ("multisine", "strokes"), "trajectory", "multisine | strokes")
        _require(type(self.seed) is int and 0 <= self.seed < 2**31, "seed", "an integer ≥ 0")
        _finite(self.token_ttl_s, "token_ttl_s", 60.0, 30 * 86400.0)
        _require(
            len(self.patients) in (0, self.users)
            and all(isinstance(p, str) for p in self.patients),
            "patients",
            'one code (or "") per slot',
        )
        for i, ph in enumerate(self.plan):
            _require(isinstance(ph, Phase), "plan", "a list of phases")
            _require(0 < len(ph.name) <= 40, "plan", "phase names of 1–40 characters")
            last = i == len(self.plan) - 1
            _require(
                type(ph.trials) is int and (0 if last else 1) <= ph.trials <= 1000,
                "plan",
                "1–1000 trials per phase (0 = no limit, last phase only)",
            )
        names = [ph.name for ph in self.plan]
        _require(len(set(names)) == len(names), "plan", "distinct phase names")
        _require(
            isinstance(self.channel, str) and self.channel in CHANNELS,
            "channel",
            " | ".join(CHANNELS),
        )
        _require(isinstance(self.deadband, bool), "deadband", "true or false")

    def phases(self) -> tuple[Phase, ...]:
        return self.plan or (Phase("training", self.condition, self.trials),)

    def link_profile(self, i: int, j: int) -> LinkProfile:
        for a, b, text in self.pair_latency:
            if {a, b} == {i, j}:
                return parse_profile(text)
        return parse_profile(self.latency)

    def latency_label(self) -> str:
        if not self.pair_latency:
            return self.latency
        pairs = ",".join(f"{i}-{j}={p}" for i, j, p in self.pair_latency)
        return f"{self.latency};{pairs}"

    def patient(self, slot: int) -> str | None:
        return (self.patients[slot] or None) if self.patients else None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["condition"] = self.condition.value
        d["pair_latency"] = [list(p) for p in self.pair_latency]
        d["patients"] = list(self.patients)
        d["plan"] = [ph.to_json() for ph in self.plan]
        return d

    @classmethod
    def from_json(cls, data: Any) -> RoomConfig:
        if not isinstance(data, dict):
            raise ConfigError("a room config must be a JSON object")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown field(s) {unknown}; known: {sorted(known)}")
        kw = dict(data)
        if "condition" in kw:
            if not isinstance(kw["condition"], str):
                raise ConfigError("condition: solo | visual | haptic")
            try:
                kw["condition"] = Condition.parse(kw["condition"])
            except ValueError as exc:
                raise ConfigError(f"condition: {exc}") from None
        for key in (
            "resistance_n",
            "seconds",
            "countdown_s",
            "rest_s",
            "reconnect_window_s",
            "token_ttl_s",
        ):
            if key in kw and type(kw[key]) is int:
                kw[key] = float(kw[key])
        if "pair_latency" in kw:
            pl = kw["pair_latency"]
            if not isinstance(pl, list) or not all(
                isinstance(p, list)
                and len(p) == 3
                and type(p[0]) is int
                and type(p[1]) is int
                and isinstance(p[2], str)
                for p in pl
            ):
                raise ConfigError("pair_latency: a list of [i, j, profile] triples")
            kw["pair_latency"] = tuple((p[0], p[1], p[2]) for p in pl)
        if "patients" in kw:
            if not isinstance(kw["patients"], list):
                raise ConfigError('patients: a list with one code (or "") per slot')
            kw["patients"] = tuple(kw["patients"])
        if "plan" in kw:
            kw["plan"] = _plan(kw["plan"])
        return cls(**kw)


def _plan(data: Any) -> tuple[Phase, ...]:
    if not isinstance(data, list):
        raise ConfigError("plan: a list of {phase, condition, trials}")
    out = []
    for item in data:
        if not isinstance(item, dict) or set(item) - {"phase", "condition", "trials"}:
            raise ConfigError('plan: each phase is {"phase": name, "condition": …, "trials": n}')
        try:
            cond = Condition.parse(str(item.get("condition", "")))
        except ValueError as exc:
            raise ConfigError(f"plan: {exc}") from None
        name, trials = item.get("phase"), item.get("trials", 1)
        if not isinstance(name, str) or type(trials) is not int:
            raise ConfigError("plan: a phase needs a name (text) and a whole number of trials")
        out.append(Phase(name, cond, trials))
    return tuple(out)


def _require(ok: bool, name: str, accepted: str) -> None:
    if not ok:
        raise ConfigError(f"{name}: expected {accepted}")


def _finite(value: Any, name: str, lo: float, hi: float) -> None:
    ok = type(value) in (int, float) and math.isfinite(value) and lo <= value <= hi
    _require(ok, name, f"a number in [{lo:g}, {hi:g}]")
