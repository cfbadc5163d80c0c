"""``make demo`` / ``haptinet demo``: a headless 3-user haptic co-op session on the defaults.

A short session in the paper's shape (Fig. 4C): a solo baseline, then haptic co-op trials over an
emulated intercity link (A–B, ≈ 34.5 ms) without compensation, with CVMP and with the ILMP, then
a table.
Everything is simulated and in virtual time; nothing listens on the network.
"""

from __future__ import annotations

from devices.headless import TrialConfig, run_trial
from game.conditions import Condition
from game.latency import PROFILES
from harness.progress import ProgressLine


def run_demo(seconds: float = 20.0, seed: int = 1) -> int:
    link = PROFILES["intercity-ab"]
    plan = [("baseline", TrialConfig(Condition.SOLO, users=1, seconds=seconds, seed=seed))]
    for predictor in ("nmp", "cvmp", "ilmp"):
        config = TrialConfig(
            Condition.HAPTIC, users=3, predictor=predictor, link=link, seconds=seconds, seed=seed
        )
        plan.append((f"co-op {predictor.upper()}", config))
    print(
        f"HaptiNet demo: 3 simulated people, R = 10 N, link {link.name} "
        f"({link.delay_ms:g} ms ± {link.jitter_ms:g} ms), {seconds:g}-s trials, seed {seed}"
    )
    rows = []
    for label, config in plan:
        result = run_trial(config, progress=ProgressLine(f"{label:>11}"))
        rows.append((label, config, result.metrics))
    print()
    header = (
        f"{'trial':>11} {'users':>5} {'pred':>5} {'delay':>6} {'score':>6} {'MAE cm':>7} "
        f"{'|ΣF_h| N':>9} {'copy err mm':>11} {'max F N':>8}"
    )
    print(header)
    print("-" * len(header))
    for label, config, m in rows:
        err = m["position_error_mm"]
        print(
            f"{label:>11} {config.users:5d} {config.predictor if config.users > 1 else '—':>5} "
            f"{config.link.delay_ms:6.1f} {m['score']:6.1f} {m['tracking_mae_cm']:7.2f} "
            f"{m['resultant_force_n']:9.2f} {(f'{err:.2f}') if err is not None else '—':>11} "
            f"{m['max_rendered_force_n']:8.2f}"
        )
    return 0
