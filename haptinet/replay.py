"""``haptinet replay``: every predictor, offline, on the partner packets a networked trial recorded.

A lab measures the ILMP on its own patients without running them again: the server recorded
every 100 Hz state packet it received (``server.records`` :class:`~server.records.LogRow`: the
sender's send time ``t_s`` and the server's receive time ``rx_s``, both on the server clock).
For each receiving slot i and partner j the replay rebuilds when each of j's packets reached
i's 1 kHz loop, feeds them to a fresh predictor exactly as ``devices.terminal.Terminal`` does
(``observe(packet, t_tick)`` on the first tick at or after its arrival, ``predict(t_tick)`` on
every tick), and scores the copy against where j truly was.

Definitions (the headless runner's, ``devices.headless.analyse`` / ``game.metrics.copy_error_mm``,
on what a networked trial has):

- **time base** — game time g = server time − t0 (t0 = ``t_s − game_t_s`` of the rows); ticks at
  g = k·T_loc, 0 ≤ g < ``seconds``, analysed from ``game.trial_metrics.WARMUP_S`` on.
- **arrival** of j's packet at i — ``rx_s + d(j→i) + δ_i``: the server's receive time, the
  room's emulated one-way delay of the link j→i (its mean: the relay's per-packet jitter draws
  are not recorded) and δ_i, the way down from the server to i's loop. δ_i is calibrated from
  the records: the receiving agent's own measured mean packet age (``link_delay_ms``, the
  trial's per-user metric) minus the mean of ``rx_s + d − t_s`` over its partners' packets and
  half a tick (the loop hands a packet over on the next tick); never below 0. ``downstream_ms``
  fixes it instead. Packets the relay's emulated loss dropped are not known: the replay sees
  every packet the server received.
- **truth** — j's position at tick g: j's own recorded packets (``x_m`` at ``game_t_s``)
  linearly interpolated (over 10 ms the interpolation is off by ≤ a·T_net²/8 ≈ 0.01 mm at an
  arm's 1 m/s²); ticks outside j's first..last packet are not scored.
- **position error** — |copy − truth| over the scored ticks, in mm: mean, 95th percentile and
  max per (receiver, partner, predictor); ``position_error_mm`` of a predictor is the mean of its
  pairs' means (the headless runner's figure). Ticks before the first arrival, or more than
  ``STALE_AFTER_S`` after the latest (where the live terminal fades the partner out), are not
  scored.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from game.latency import LinkProfile, parse_profile
from game.params import T_LOC_S
from game.state import TerminalState
from game.trial_metrics import WARMUP_S
from game.trial_plan import trial_trajectory
from predictors.base import Channel, MotionPredictor
from predictors.ilmp import TrajectoryWindow
from predictors.model_file import ModelBundle
from predictors.registry import PREDICTORS, check_predictor, load_bundle, make_predictor

FloatArray = NDArray[np.float64]

#: ``devices.terminal.Terminal``'s default: a partner silent this long is faded out.
STALE_AFTER_S: Final = 0.1
#: The loop hands a packet over on the first tick after it was read: on average half a tick late.
HALF_TICK_S: Final = 0.5 * T_LOC_S
#: How closely the replay reproduces the live copies' position error: the trial's figure (mean
#: over its pairs) within TOLERANCE_MM + TOLERANCE_REL × the live figure, and each pair's p95
#: within 2·TOLERANCE_MM + TOLERANCE_REL × the live p95. What separates the two is only the
#: arrival time the replay rebuilds: each packet's own way down varies by ~0.1–1 ms on
#: loopback (a packet handed over a tick apart moves the copy by about a tick of the partner's
#: motion), and a stall of the receiving PC's network or loop process delays packets where the
#: records cannot see it (the live copy is then worse than the replay's for those ticks; one
#: pair's mean can move by 0.2 mm on a loaded PC, and on a slow day, with a 32-ms stall, a pair's
#: p95 moved by 0.6 mm: the tolerance holds once those late reads are put back).
#: Measured on loopback (tests/e2e/test_replay_trial.py, 30 ms, ILMP, ≈ 0.45 mm): figures
#: agree to ≤ 0.02 mm per pair when the PC keeps up, and 92–94 % of ticks render the identical
#: copy.
TOLERANCE_MM: Final = 0.1
TOLERANCE_REL: Final = 0.1
#: Arrival comparisons absorb the binary rounding of tick times (as ``game.latency`` does).
_EPS_S: Final = 1e-9


class ReplayError(ValueError):
    """The trial cannot be replayed; the message says why."""


@dataclass(frozen=True)
class RecordedTrial:
    """What the replay needs of one recorded trial (built by :func:`load_recorded`)."""

    trial_id: int
    users: int
    seconds: float
    predictor: str
    trajectory: str
    trajectory_seed: int
    latency_profile: str
    #: Every packet the server received, as recorded (``server.records.LogRow`` or alike).
    rows: Sequence[Any]
    #: The receiving agent's mean measured packet age per slot (ms; None: not recorded).
    link_delay_ms: Sequence[float | None]
    condition: str = "haptic"


@dataclass(frozen=True)
class PairError:
    receiver: int
    partner: int
    predictor: str
    mean_mm: float
    p95_mm: float
    max_mm: float
    ticks: int


def link_profiles(label: str, users: int) -> dict[tuple[int, int], LinkProfile]:
    """The directed links of a trial from its recorded ``latency_profile``: the room's
    ``latency`` and, after ``;``, its per-pair ``i-j=profile`` overrides (``RoomConfig.
    latency_label``), both directions."""
    default, _, pairs = label.partition(";")
    base = parse_profile(default)
    out = {(i, j): base for i in range(users) for j in range(users) if i != j}
    if pairs.strip():
        # A key=value profile has commas of its own: a new pair starts only at "i-j=".
        for part in re.split(r",(?=\s*\d+\s*-\s*\d+\s*=)", pairs):
            m = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*=(.+)", part)
            if m is None:
                raise ReplayError(f"latency profile {label!r}: cannot read pair {part!r}")
            i, j, profile = int(m.group(1)), int(m.group(2)), parse_profile(m.group(3))
            out[(i, j)] = out[(j, i)] = profile
    return out


def game_t0(rows: Sequence[Any]) -> float:
    """The trial's t0 on the server clock: ``t_s − game_t_s`` (the same for every row)."""
    if not rows:
        raise ReplayError("the trial has no recorded packets")
    return float(np.median([r.t_s - r.game_t_s for r in rows]))


def packets_of(rows: Sequence[Any], slot: int) -> list[Any]:
    """``slot``'s rows in send order, each packet once (a resent seq is kept the first time)."""
    seen: set[int] = set()
    out = []
    for r in sorted((r for r in rows if r.slot == slot), key=lambda r: (r.t_s, r.seq)):
        if r.seq not in seen:
            seen.add(r.seq)
            out.append(r)
    return out


def as_state(row: Any) -> TerminalState:
    """A recorded row as the receiving terminal took it: its send time on game time."""
    return TerminalState(
        row.slot,
        row.seq,
        row.game_t_s,
        row.x_m,
        row.v_m_s,
        row.box_x_m,
        row.box_v_m_s,
        row.force_n,
        row.flags,
    )


def downstream_s(
    rows: Sequence[Any],
    receiver: int,
    links: Mapping[tuple[int, int], LinkProfile],
    link_delay_ms: float | None,
) -> float:
    """δ_i: the receiving agent's measured mean age minus what the records explain of it."""
    if link_delay_ms is None or not math.isfinite(link_delay_ms):
        return 0.0
    explained = [
        r.rx_s + links[(r.slot, receiver)].delay_ms * 1e-3 - r.t_s
        for r in rows
        if r.slot != receiver
    ]
    if not explained:
        return 0.0
    return max(0.0, link_delay_ms * 1e-3 - float(np.mean(explained)) - HALF_TICK_S)


def ticks_of(seconds: float, dt_s: float = T_LOC_S) -> FloatArray:
    """The loop's ticks in game time, 0 ≤ g < seconds."""
    return np.arange(round(seconds / dt_s), dtype=float) * dt_s


def replay_copy(
    packets: Sequence[TerminalState],
    arrival_s: Sequence[float],
    predictor: MotionPredictor,
    ticks: NDArray[np.floating[Any]],
    stale_after_s: float = STALE_AFTER_S,
    judged_s: Sequence[float] | None = None,
) -> FloatArray:
    """The copy x a receiving terminal's ``predictor`` renders on each tick (NaN: no copy yet,
    or the partner is stale). A packet is observed on the first tick at or after its arrival,
    with that tick as its receive time, as the agent's loop hands them over.

    ``judged_s``: per packet, the receive time to observe it with instead (an agent's trial
    log keeps the one its ILMP planned with, when the network process read the packet: the
    guard's trust depends on it; devices/agent/partner_plans.py)."""
    order = sorted(range(len(packets)), key=lambda k: arrival_s[k])
    out = np.full(len(ticks), np.nan)
    k = 0
    last_rx = -math.inf
    for n, t in enumerate(ticks.tolist()):
        while k < len(order) and arrival_s[order[k]] <= t + _EPS_S:
            at = order[k]
            predictor.observe(packets[at], t if judged_s is None else judged_s[at])
            last_rx = t
            k += 1
        if t - last_rx > stale_after_s:
            continue
        p = predictor.predict(t)
        if p is not None:
            out[n] = p[0]
    return out


def truth_at(t_sent_s: FloatArray, x_m: FloatArray, ticks: NDArray[np.floating[Any]]) -> FloatArray:
    """The partner's position on each tick: its packets linearly interpolated (NaN outside)."""
    out: FloatArray = np.asarray(np.interp(ticks, t_sent_s, x_m), dtype=np.float64)
    out[(ticks < t_sent_s[0]) | (ticks > t_sent_s[-1])] = np.nan
    return out


def error_stats(copy_x: FloatArray, true_x: FloatArray) -> tuple[float, float, float, int]:
    """(mean, p95, max) of |copy − truth| in mm over the ticks where both exist, and how many."""
    ok = np.isfinite(copy_x) & np.isfinite(true_x)
    if not ok.any():
        return math.nan, math.nan, math.nan, 0
    err = np.abs(copy_x[ok] - true_x[ok]) * 1e3
    return float(np.mean(err)), float(np.percentile(err, 95)), float(np.max(err)), int(ok.sum())


def replay_trial(
    trial: RecordedTrial,
    predictors: Sequence[str] = PREDICTORS,
    model: ModelBundle | None = None,
    downstream_ms: float | None = None,
    warmup_s: float = WARMUP_S,
) -> dict[str, Any]:
    """Replay every predictor for every (receiver, partner) of a recorded trial: the report
    ``haptinet replay --json`` prints (definitions in the module docstring)."""
    names = [check_predictor(p) for p in predictors]
    if trial.users < 2 or trial.condition == "solo":
        raise ReplayError(f"trial {trial.trial_id} is solo: no partner to predict")
    rows = trial.rows
    links = link_profiles(trial.latency_profile, trial.users)
    t0 = game_t0(rows)
    ticks = ticks_of(trial.seconds)
    scored = ticks >= warmup_s
    target = trial_trajectory(trial.trajectory, trial.trajectory_seed, trial.seconds)
    bundle = model if model is not None or "ilmp" not in names else load_bundle()
    per_slot = {s: packets_of(rows, s) for s in range(trial.users)}
    pairs: list[PairError] = []
    arrival_report = []
    for i in range(trial.users):
        recorded = trial.link_delay_ms[i] if i < len(trial.link_delay_ms) else None
        delta = (
            downstream_ms * 1e-3
            if downstream_ms is not None
            else downstream_s(rows, i, links, recorded)
        )
        ages: list[float] = []
        for j in range(trial.users):
            if j == i or len(per_slot[j]) < 2:
                continue
            pk = per_slot[j]
            d = links[(j, i)].delay_ms * 1e-3
            arrival = [r.rx_s - t0 + d + delta for r in pk]
            states = [as_state(r) for r in pk]
            # The tick each packet is handed over on, for the age the replay reconstructs.
            ages += [
                math.ceil((a - _EPS_S) / T_LOC_S) * T_LOC_S - s.t_sent_s
                for a, s in zip(arrival, states, strict=True)
            ]
            t_sent = np.array([s.t_sent_s for s in states])
            true_x = truth_at(t_sent, np.array([s.proxy_x_m for s in states]), ticks)
            true_x[~scored] = np.nan
            for name in names:
                pred = make_predictor(
                    name, Channel.PROXY, target=TrajectoryWindow(target), model=bundle
                )
                copy_x = replay_copy(states, arrival, pred, ticks)
                mean, p95, mx, n = error_stats(copy_x, true_x)
                pairs.append(PairError(i, j, name, mean, p95, mx, n))
        arrival_report.append(
            {
                "receiver": i,
                "downstream_ms": delta * 1e3,
                "recorded_link_delay_ms": recorded,
                "replayed_link_delay_ms": float(np.mean(ages)) * 1e3 if ages else None,
            }
        )
    summary = {}
    for name in names:
        means = [p.mean_mm for p in pairs if p.predictor == name and p.ticks]
        summary[name] = float(np.mean(means)) if means else None
    return {
        "trial": trial.trial_id,
        "users": trial.users,
        "seconds": trial.seconds,
        "live_predictor": trial.predictor,
        "latency_profile": trial.latency_profile,
        "trajectory": trial.trajectory,
        "trajectory_seed": trial.trajectory_seed,
        "t0_s": t0,
        "warmup_s": warmup_s,
        "arrival": arrival_report,
        "pairs": [_finite(asdict(p)) for p in pairs],
        "position_error_mm": summary,
    }


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    """NaN → None, so the JSON reads ``null`` (as the other metrics do)."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in d.items()}


def load_recorded(store: Any, trial_id: int) -> RecordedTrial:
    """A trial out of ``server.records.Store`` (or anything with its ``trial``,
    ``trial_log`` and ``trial_metrics``)."""
    rec = store.trial(trial_id)
    if rec is None:
        raise ReplayError(f"no trial {trial_id} in the records")
    metrics = store.trial_metrics(trial_id)
    delays = [u.get("link_delay_ms") for u in metrics["users"]]
    return RecordedTrial(
        trial_id=rec.id,
        users=rec.users,
        seconds=rec.seconds,
        predictor=rec.predictor,
        trajectory=rec.trajectory,
        trajectory_seed=rec.trajectory_seed,
        latency_profile=rec.latency_profile,
        rows=store.trial_log(trial_id),
        link_delay_ms=delays,
        condition=rec.condition,
    )


def format_report(report: Mapping[str, Any]) -> str:
    lines = [
        f"trial {report['trial']} · {report['users']} users · {report['seconds']:g} s · "
        f"live predictor {report['live_predictor']} · link {report['latency_profile']} · "
        f"scored from {report['warmup_s']:g} s",
    ]
    for a in report["arrival"]:
        rec = a["recorded_link_delay_ms"]
        rep = a["replayed_link_delay_ms"]
        lines.append(
            f"  slot {a['receiver']}: way down {a['downstream_ms']:.2f} ms; packet age "
            f"{_num(rep)} ms replayed, {_num(rec)} ms measured live"
        )
    lines.append("  receiver  partner  predictor   mean mm    p95 mm    max mm   ticks")
    for p in report["pairs"]:
        lines.append(
            f"  {p['receiver']:>8}  {p['partner']:>7}  {p['predictor']:<9} {_num(p['mean_mm'])}"
            f"  {_num(p['p95_mm'])}  {_num(p['max_mm'])}  {p['ticks']:>6}"
        )
    summary = report["position_error_mm"]
    lines.append(
        "  position error (mean of pairs): "
        + ", ".join(f"{k} {_num(v).strip()} mm" for k, v in summary.items())
    )
    return "\n".join(lines) + "\n"


def _num(value: float | None) -> str:
    return "     n/a" if value is None else f"{value:8.2f}"


# -- the command ------------------------------------------------------------------------------
def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="run every predictor offline on a recorded networked trial; their position error",
        description="Replay the partner packets a networked trial recorded through each "
        "predictor, as the receiving terminal would have, and report per receiving slot × "
        "partner × predictor how far the copy was from where the partner truly was (mean, "
        "95th percentile, max in mm). Definitions in haptinet/replay.py.",
    )
    p.add_argument("trial", type=int, metavar="TRIAL_ID", help="the trial's id in the records")
    p.add_argument(
        "--records",
        type=Path,
        default=None,
        help="the SQLite records file (default: ./haptinet-data/haptinet.sqlite)",
    )
    p.add_argument(
        "--predictors", default=",".join(PREDICTORS), help="comma list (default: nmp,cvmp,ilmp)"
    )
    p.add_argument("--model", type=Path, default=None, help="ILMP model (default: shipped)")
    p.add_argument(
        "--downstream-ms",
        type=float,
        default=None,
        help="server → receiving loop delay (default: calibrated from the recorded packet ages)",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON report here")
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from server.records import Store

    path = args.records or Path("haptinet-data") / "haptinet.sqlite"
    if not Path(path).is_file():
        raise SystemExit(f"haptinet: no records file {path}")
    try:
        names = [check_predictor(n) for n in args.predictors.split(",") if n.strip()]
        model = load_bundle(args.model) if "ilmp" in names else None
        store = Store(path)
        try:
            trial = load_recorded(store, args.trial)
        finally:
            store.close()
        report = replay_trial(trial, names, model, args.downstream_ms)
    except ValueError as exc:
        raise SystemExit(f"haptinet: {exc}") from None
    text = json.dumps(report, sort_keys=True)
    if args.out is not None:
        Path(args.out).write_text(text + "\n")
    sys.stdout.write(text + "\n" if args.json else format_report(report))
    return 0
