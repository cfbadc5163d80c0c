"""A room's haptic channel and deadband through the HTTP API: refused with the field named,
kept in the room's status and its recorded config, and a trial's (what it ran) in every JSON
reader of trials — the room's, one trial, the patient's history and the patient's export."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.record_ops import TrialStarted
from tests.server.harness import create_room, running_server, therapist_session


@pytest.mark.asyncio
async def test_channel_and_deadband_from_the_room_form_to_the_trial_records(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        for bad, field in (({"channel": "passive"}, "channel"), ({"deadband": 1}, "deadband")):
            r = await s.post("/api/rooms", json={"users": 2, **bad})
            assert r.status == 400
            assert f"room config: {field}: expected" in (await r.json())["error"], bad

        assert (await s.post("/api/patients", json={"code": "P01"})).status == 201
        made = await create_room(
            s, users=2, predictor="cvmp", channel="passivity", deadband=True, patients=["P01", ""]
        )
        rid = made["room"]["id"]
        cfg = made["room"]["config"]
        assert (cfg["channel"], cfg["deadband"]) == ("passivity", True)
        st = await (await s.get(f"/api/rooms/{rid}")).json()
        assert (st["config"]["channel"], st["config"]["deadband"]) == ("passivity", True)
        plain = await create_room(s, users=1)
        assert (plain["room"]["config"]["channel"], plain["room"]["config"]["deadband"]) == (
            "gain",
            False,
        )
        await srv.hub.flush_records()
        recorded = await srv.hub.room_record(rid)
        assert recorded is not None
        assert (recorded.config["channel"], recorded.config["deadband"]) == ("passivity", True)

        # A trial as the room hands it to the records (what it ran), then read over the API.
        started = TrialStarted(
            rid, 1, "haptic", 10.0, "cvmp", "0ms", 2, 20.0, "multisine", 1, srv.hub.now(),
            ("P01", None), "training", channel="passivity", deadband=True,
        )  # fmt: skip
        srv.hub.writer.write([started])
        await srv.hub.flush_records()
        [trial] = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert (trial["channel"], trial["deadband"]) == ("passivity", True)
        one = (await (await s.get(f"/api/trials/{trial['id']}")).json())["trial"]
        assert (one["channel"], one["deadband"]) == ("passivity", True)
        [mine] = (await (await s.get("/api/patients/P01/trials")).json())["trials"]
        assert (mine["channel"], mine["deadband"]) == ("passivity", True)
        [exported] = (await (await s.get("/api/patients/P01/export")).json())["trials"]
        assert (exported["channel"], exported["deadband"]) == ("passivity", True)
