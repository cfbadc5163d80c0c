"""``haptinet doctor``: every verdict branch on constructed findings, the probes, one real run."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import replace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from devices.doctor import as_json
from devices.doctor_findings import (
    EXIT_CODES,
    NOT_READY,
    READY,
    SIMULATION_ONLY,
    Findings,
    LoopCost,
    Rights,
    ServerTrip,
    TimerFindings,
    Verdict,
    verdict,
)
from devices.doctor_probes import http_base, measure_server, read_clocksource, read_governor

FIFO_REFUSAL = "SCHED_FIFO refused (RLIMIT_RTPRIO is 0, no CAP_SYS_NICE): ... limits.conf ..."
LOCK_REFUSAL = "memory not locked (RLIMIT_MEMLOCK is 8 MiB, ...): ... LimitMEMLOCK=infinity."


def good() -> Findings:
    return Findings(
        timer=TimerFindings(30.0, 30_000, 0, 0, 0, p50_us=40.0, p99_us=120.0, max_us=600.0),
        loop=LoopCost(3, "ilmp", 3000, cpu_us_per_tick=100.0, share=0.10),
        rights=Rights("auto", "SCHED_FIFO", 80, None, True, 1, 2, 0, None, (), "real-time: …"),
        governor="performance",
        clocksource="tsc",
        server=ServerTrip("http://127.0.0.1:8080", 20, median_ms=1.0, max_ms=3.0),
    )


def with_timer(f: Findings, **kw: Any) -> Findings:
    return replace(f, timer=replace(f.timer, **kw))


def with_rights(f: Findings, **kw: Any) -> Findings:
    return replace(f, rights=replace(f.rights, **kw))


def with_loop(f: Findings, share: float) -> Findings:
    return replace(f, loop=replace(f.loop, share=share, cpu_us_per_tick=share * 1000.0))


def one_reason(v: Verdict, level: str) -> str:
    assert v.level == level
    assert v.exit_code == EXIT_CODES[level]
    assert len(v.reasons) == 1, v.reasons
    return v.reasons[0]


def test_a_good_pc_is_ready_with_no_reasons_and_no_advice() -> None:
    v = verdict(good())
    assert (v.level, v.exit_code, v.reasons, v.advice) == (READY, 0, (), ())
    assert v.text() == "ready"


def test_the_thresholds_themselves_are_still_ready() -> None:
    f = with_loop(with_timer(good(), p99_us=200.0, max_us=1000.0), 0.30)
    f = replace(f, server=replace(good().server or ServerTrip("x", 0), median_ms=100.0))
    assert verdict(f).level == READY


# -- what keeps a real robot off (simulation only) ----------------------------------------------
def test_no_sched_fifo_is_simulation_only_and_carries_the_grant_howto() -> None:
    f = with_rights(good(), policy="SCHED_OTHER", priority=0, nice=-10, refusals=(FIFO_REFUSAL,))
    reason = one_reason(verdict(f), SIMULATION_ONLY)
    assert reason.startswith("The 1 kHz loop gets no SCHED_FIFO on this PC")
    assert reason.endswith(FIFO_REFUSAL)


def test_realtime_off_says_to_measure_with_it() -> None:
    f = with_rights(good(), mode="off", policy="SCHED_OTHER", priority=0, memory_locked=False)
    v = verdict(f)
    assert v.level == SIMULATION_ONLY
    assert len(v.reasons) == 2
    assert all(r.endswith("run the doctor with --realtime auto.") for r in v.reasons)


def test_unlocked_memory_is_simulation_only_and_carries_the_howto() -> None:
    f = with_rights(good(), memory_locked=False, refusals=(LOCK_REFUSAL,))
    reason = one_reason(verdict(f), SIMULATION_ONLY)
    assert reason.startswith("The loop cannot lock its memory (mlockall)")
    assert reason.endswith(LOCK_REFUSAL)


@pytest.mark.parametrize(("p99", "mx"), [(201.0, 600.0), (120.0, 1001.0), (1500.0, 40_000.0)])
def test_late_timer_wakeups_keep_a_real_robot_off(p99: float, mx: float) -> None:
    reason = one_reason(verdict(with_timer(good(), p99_us=p99, max_us=mx)), SIMULATION_ONLY)
    assert reason.startswith(f"Timer wake-ups are late by {p99:.0f} µs at p99 and {mx:.0f} µs")
    assert "(a real robot needs ≤ 200 µs and ≤ 1000 µs)" in reason
    assert "set the CPU governor to performance" in reason and "--spin-us 500" in reason


def test_late_wakeups_without_fifo_say_to_grant_it_first() -> None:
    f = with_rights(with_timer(good(), p99_us=500.0), policy="SCHED_OTHER", priority=0)
    v = verdict(f)
    timer = [r for r in v.reasons if r.startswith("Timer")]
    assert len(timer) == 1 and "grant SCHED_FIFO (above)" in timer[0]


def test_a_loop_over_30_percent_keeps_a_real_robot_off() -> None:
    reason = one_reason(verdict(with_loop(good(), 0.35)), SIMULATION_ONLY)
    assert reason.startswith("One tick of the loop (3 users, ILMP) costs 350 µs of CPU, 35% of")
    assert "(a real robot needs ≤ 30%)" in reason


@pytest.mark.parametrize("governor", ["powersave", "performance,powersave"])
def test_the_powersave_governor_keeps_a_real_robot_off(governor: str) -> None:
    reason = one_reason(verdict(replace(good(), governor=governor)), SIMULATION_ONLY)
    assert reason.startswith(f"The CPU frequency governor is {governor!r}")
    assert "cpupower frequency-set -g performance" in reason


def test_a_slow_server_round_trip_keeps_a_real_robot_off() -> None:
    f = replace(good(), server=ServerTrip("http://far:8080", 20, median_ms=150.0, max_ms=300.0))
    reason = one_reason(verdict(f), SIMULATION_ONLY)
    assert reason.startswith("The round trip to http://far:8080 takes 150 ms (median; ≤ 100 ms")


# -- what keeps even a simulation off (not ready) -----------------------------------------------
@pytest.mark.parametrize(("p99", "mx"), [(2001.0, 10_000.0), (500.0, 50_001.0)])
def test_very_late_wakeups_are_not_ready(p99: float, mx: float) -> None:
    reason = one_reason(verdict(with_timer(good(), p99_us=p99, max_us=mx)), NOT_READY)
    assert "(even a simulation needs ≤ 2000 µs and ≤ 50000 µs)" in reason


def test_a_loop_over_70_percent_is_not_ready() -> None:
    reason = one_reason(verdict(with_loop(good(), 0.8)), NOT_READY)
    assert "(even a simulation needs ≤ 70%): this PC is too slow" in reason


def test_an_unreachable_server_is_not_ready() -> None:
    f = replace(good(), server=ServerTrip("http://x:1", 0, error="Connection refused"))
    reason = one_reason(verdict(f), NOT_READY)
    assert reason.startswith("Cannot reach the server http://x:1 (Connection refused): check")


def test_not_ready_lists_every_reason_simulation_blockers_first() -> None:
    f = replace(
        with_rights(with_loop(good(), 0.9), memory_locked=False, refusals=(LOCK_REFUSAL,)),
        governor="powersave",
    )
    v = verdict(f)
    assert v.level == NOT_READY and v.exit_code == 2
    assert [r.split(" ")[0] for r in v.reasons] == ["One", "The", "The"]
    assert v.text() == "not ready: " + " ".join(v.reasons)


# -- advice does not change the verdict -------------------------------------------------------
def test_unknown_governor_other_clocksource_and_one_core_are_advice_only() -> None:
    f = with_rights(replace(good(), governor="unknown", clocksource="hpet"), cpus=1)
    v = verdict(f)
    assert v.level == READY and v.reasons == ()
    assert len(v.advice) == 3
    assert v.advice[0].startswith("The CPU frequency governor cannot be read")
    assert v.advice[1].startswith("The clock source is 'hpet', not tsc")
    assert v.advice[2].startswith("This PC has one core")


def test_no_server_given_is_no_reason() -> None:
    assert verdict(replace(good(), server=None)).level == READY


def test_json_has_the_verdict_and_every_finding() -> None:
    f = with_loop(good(), 0.35)
    d = as_json(f, verdict(f))
    assert (d["verdict"], d["exit_code"], len(d["reasons"])) == (SIMULATION_ONLY, 1, 1)
    assert set(d["findings"]) == {"timer", "loop", "rights", "governor", "clocksource", "server"}
    assert d["findings"]["loop"]["share"] == 0.35
    json.dumps(d)  # plain JSON types only


# -- the probes -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("url", "base"),
    [
        ("ws://127.0.0.1:8080", ("http", "127.0.0.1", 8080)),
        ("wss://clinic.example/ws/terminal", ("https", "clinic.example", 443)),
        ("http://host:1/", ("http", "host", 1)),
        ("host:9000", ("http", "host", 9000)),
    ],
)
def test_http_base(url: str, base: tuple[str, str, int]) -> None:
    assert http_base(url) == base


@pytest.mark.parametrize("bad", ["ftp://host", "http://"])
def test_bad_server_urls(bad: str) -> None:
    with pytest.raises(ValueError, match="server must be"):
        http_base(bad)


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive, as the doctor's connection expects
    status = 200
    hits = 0

    def do_GET(self) -> None:
        type(self).hits += 1
        body = b'{"username": null}' if self.path == "/api/me" else b"{}"
        self.send_response(self.status if self.path == "/api/me" else 404)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *_args: Any) -> None:
        pass


@pytest.fixture
def http_server() -> Iterator[tuple[str, type[_Handler]]]:
    handler = type("H", (_Handler,), {"hits": 0, "status": 200})
    srv = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"ws://127.0.0.1:{srv.server_address[1]}", handler
    finally:
        srv.shutdown()
        srv.server_close()


def test_the_server_round_trip_is_measured_on_api_me(
    http_server: tuple[str, type[_Handler]],
) -> None:
    url, handler = http_server
    trip = measure_server(url, requests=5)
    assert trip.error is None
    assert trip.requests == 5 and handler.hits == 6  # one more: the connection's handshake
    assert trip.median_ms is not None and trip.max_ms is not None
    assert 0.0 < trip.median_ms <= trip.max_ms


def test_a_server_error_is_an_unreachable_server(
    http_server: tuple[str, type[_Handler]],
) -> None:
    url, handler = http_server
    handler.status = 500
    trip = measure_server(url, requests=3)
    assert trip.error == "HTTP 500 from /api/me"
    assert verdict(replace(good(), server=trip)).level == NOT_READY


def test_governor_and_clocksource_are_read_or_unknown(tmp_path: Path) -> None:
    for cpu, gov in ((0, "performance"), (1, "powersave"), (2, "performance")):
        d = tmp_path / f"cpu{cpu}" / "cpufreq"
        d.mkdir(parents=True)
        (d / "scaling_governor").write_text(gov + "\n")
    assert read_governor(str(tmp_path / "cpu*" / "cpufreq" / "scaling_governor")) == (
        "performance,powersave"
    )
    assert read_governor(str(tmp_path / "none*" / "scaling_governor")) == "unknown"
    (tmp_path / "cs").write_text("tsc\n")
    assert read_clocksource(str(tmp_path / "cs")) == "tsc"
    assert read_clocksource(str(tmp_path / "missing")) == "unknown"


# -- the real command -------------------------------------------------------------------------
def test_doctor_runs_for_real_and_its_json_is_consistent() -> None:
    argv = ["doctor", "--seconds", "1", "--loop-ticks", "300", "--json"]
    proc = subprocess.run(
        [sys.executable, "-m", "haptinet", *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )
    d = json.loads(proc.stdout)
    assert proc.returncode == d["exit_code"] == EXIT_CODES[d["verdict"]]
    f = d["findings"]
    t, loop, r = f["timer"], f["loop"], f["rights"]
    assert t["ticks"] + t["skipped_ticks"] == 1000  # every 1-ms deadline of the second
    assert 0.0 <= t["p50_us"] <= t["p99_us"] <= t["max_us"]
    assert 0 <= t["late_ticks"] <= t["ticks"]
    assert (loop["users"], loop["predictor"], loop["ticks"]) == (3, "ilmp", 300)
    assert loop["cpu_us_per_tick"] > 0.0
    assert loop["share"] == pytest.approx(loop["cpu_us_per_tick"] / loop["period_us"])
    assert r["grant"].startswith("real-time: " + r["policy"])
    assert (r["priority"] > 0) == (r["policy"] == "SCHED_FIFO")
    said = r["refusals"]
    assert sum(x.startswith("SCHED_FIFO refused") for x in said) == (r["policy"] != "SCHED_FIFO")
    assert sum(x.startswith("memory not locked") for x in said) == (not r["memory_locked"])
    assert f["server"] is None
    assert f["governor"] and f["clocksource"]
    # The verdict is the pure function of the findings it printed.
    findings = Findings(
        TimerFindings(**t),
        LoopCost(**loop),
        Rights(**{**r, "refusals": tuple(r["refusals"])}),
        f["governor"],
        f["clocksource"],
        None,
    )
    v = verdict(findings)
    assert (v.level, list(v.reasons), list(v.advice)) == (d["verdict"], d["reasons"], d["advice"])
    assert "timer wake-ups" in proc.stderr  # progress goes to stderr, JSON alone to stdout
