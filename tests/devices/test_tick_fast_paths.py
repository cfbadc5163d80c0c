"""The per-tick pieces written out for the 1 kHz loop, against their plain forms."""

from __future__ import annotations

import io
import itertools

import numpy as np

from devices.agent.trial_log import TrialRecorder
from devices.interface import DeviceLimits
from devices.safety import Flag, RemoteFade, SafetyLayer, smoothstep


def test_remote_fade_is_the_smoothstep_of_a_clamped_ramp():
    fade = RemoteFade(stale_after_s=0.1, fade_s=0.25, dt_s=0.001)
    u = 0.0
    step = 0.001 / 0.25
    fade.mark_received(0.0)
    outs = 0
    live_before = False
    for k in range(1200):
        t = k * 0.001
        if k < 300 or 700 <= k < 900:
            fade.mark_received(t)
        live = t - fade.last_rx_s <= 0.1
        if not live and live_before:
            outs += 1
        u = min(1.0, u + step) if live else max(0.0, u - step)
        live_before = live
        assert fade.update(t) == smoothstep(u), k
    assert fade.fade_outs == outs == 2


def test_safety_flags_are_plain_ints_with_the_flag_bits():
    s = SafetyLayer(DeviceLimits(max_force_n=10.0), dt_s=0.001)
    s.filter(50.0)
    assert type(s.flags) is int
    assert Flag(s.flags) == Flag.CLIPPED | Flag.SLEWED
    s.link_lost()
    s.filter(0.0)
    assert Flag(s.flags) & Flag.LINK_LOST
    s.stop()
    assert s.flags & Flag.STOPPED and s.filter(5.0) == 0.0


def test_the_link_fade_reaches_exactly_zero_and_comes_back_to_exactly_full():
    s = SafetyLayer(DeviceLimits(max_force_rate_n_per_s=1e9), dt_s=0.001, link_fade_s=0.08)
    assert s.filter(8.0) == 8.0
    s.link_lost()
    out = [s.filter(8.0) for _ in range(100)]
    assert out[-1] == 0.0 and all(b <= a for a, b in itertools.pairwise(out))
    s.link_restored()
    back = [s.filter(8.0) for _ in range(100)]
    assert back[-1] == 8.0


def test_recorder_rows_come_back_as_the_documented_columns():
    rec = TrialRecorder(2, {"room": "R", "trial": 3})
    rows = []
    rng = np.random.default_rng(1)
    for k in range(50):
        v = [float(x) for x in rng.normal(size=8)]
        row = (*v, k % 2 == 0, k > 40, (k * 7) % 64, [float(k), 0.5], [0.01 * k, -0.2])
        rec.add(*row)  # type: ignore[arg-type]
        rows.append(row)
    assert len(rec) == 50
    a = rec.arrays()
    names = ["t_game_s", "t_server_s", "lateness_s", "command_n", "handle_force_n", "x_m",
             "v_m_s", "box_x_m"]  # fmt: skip
    for i, name in enumerate(names):
        assert a[name].dtype == np.float64 and a[name].tolist() == [r[i] for r in rows]
    assert a["link_ok"].dtype == np.uint8 and a["link_ok"].tolist() == [int(r[8]) for r in rows]
    assert a["stopped"].dtype == np.uint8 and a["stopped"].tolist() == [int(r[9]) for r in rows]
    assert a["flags"].dtype == np.int32 and a["flags"].tolist() == [r[10] for r in rows]
    assert a["copy_weight"].shape == (50, 2)
    assert a["copy_weight"].tolist() == [r[11] for r in rows]
    assert a["copy_x_m"].shape == (50, 2) and a["copy_x_m"].tolist() == [r[12] for r in rows]
    assert str(a["room"]) == "R" and int(a["trial"]) == 3
    # What np.savez writes and np.load reads back, without pickles.
    buf = io.BytesIO()
    np.savez(buf, **a)  # type: ignore[arg-type]
    buf.seek(0)
    loaded = np.load(buf)
    assert loaded["flags"].tolist() == a["flags"].tolist()


def test_a_solo_recorder_has_an_empty_weight_column_and_an_empty_one_has_no_rows():
    rec = TrialRecorder(0, {})
    assert len(rec) == 0 and rec.arrays()["t_game_s"].shape == (0,)
    rec.add(0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, False, 0, [], [])
    a = rec.arrays()
    assert a["copy_weight"].shape == (1, 0) and a["copy_x_m"].shape == (1, 0)
    assert a["t_server_s"].tolist() == [1.0]
