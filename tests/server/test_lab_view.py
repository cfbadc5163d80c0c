"""The 3D lab view: the scene builder's meshcat frames, and ``/ws/lab`` on a real server."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import orjson
import pytest
import umsgpack
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from game import protocol as p
from server.lab_scene import (
    TARGET_PATH,
    LabScene,
    encode,
    handle_path,
    item_path,
    replica_path,
    scene_frames,
    translation,
)
from tests.server.harness import (
    create_room,
    hello,
    recv_until,
    running_server,
    state_frame,
    therapist_session,
)


def _decode(frames: list[bytes]) -> list[dict[str, Any]]:
    return [umsgpack.unpackb(f) for f in frames]


def test_scene_frames_decode_as_meshcat_commands() -> None:
    cmds = _decode(scene_frames(3))
    kinds = {c["type"] for c in cmds}
    assert kinds <= {"set_object", "set_transform", "set_property"}
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    for i in range(3):
        assert f"{handle_path(i)}/knob" in objects
        assert f"{replica_path(i)}/box" in objects
        assert f"/haptinet/terminal/{i}/rail" in objects
    assert f"{TARGET_PATH}/gate" in objects
    for c in cmds:
        if c["type"] == "set_transform":
            m = c["matrix"]
            assert len(m) == 16 and all(type(v) is float for v in m)
        if c["type"] == "set_object":
            obj = c["object"]
            assert obj["object"]["type"] == "Mesh"
            assert obj["geometries"][0]["uuid"] == obj["object"]["geometry"]
    # Every moving part gets a position in the replay, so a late viewer sees the current state.
    moved = {c["path"] for c in cmds if c["type"] == "set_transform"}
    assert {handle_path(i) for i in range(3)} <= moved
    assert {replica_path(i) for i in range(3)} <= moved


def test_transform_is_column_major_float64() -> None:
    m = translation(0.1, 0.2, 0.3)
    assert m.dtype.name == "float64"
    from meshcat import commands as mc  # type: ignore[import-untyped]
    from meshcat.path import Path as McPath  # type: ignore[import-untyped]

    d = umsgpack.unpackb(encode(mc.SetTransform(m, McPath(("a",)))))
    # three.js Matrix4.fromArray is column-major: the translation is elements 12–14.
    assert d["matrix"][12:15] == [0.1, 0.2, 0.3]
    assert d["matrix"][15] == 1.0


def test_scene_is_deterministic_and_sized_by_users() -> None:
    assert scene_frames(2) == scene_frames(2)  # uuids derive from paths
    one = {c["path"] for c in _decode(scene_frames(1)) if c["type"] == "set_object"}
    four = {c["path"] for c in _decode(scene_frames(4)) if c["type"] == "set_object"}
    assert len(four) > len(one)
    assert f"{handle_path(3)}/knob" in four and f"{handle_path(1)}/knob" not in one


def test_update_sends_only_what_changed() -> None:
    scene = LabScene(2)
    scene.replay({"type": "frame", "state": "ready"})
    frame = {
        "state": "running",
        "trial": 1,
        "target_x": 0.05,
        "replicas": [0.10, -0.02],
        "hands": [0.11, -0.02],
        "games": [{"slots": [0, 1], "box_x": 0.04, "items": [[0.02, 0.3]], "score": 50.0}],
    }
    first = _decode(scene.update(frame))
    paths = {(c["type"], c["path"]) for c in first}
    assert ("set_transform", handle_path(0)) in paths
    assert ("set_transform", replica_path(0)) in paths
    assert ("set_transform", TARGET_PATH) in paths
    assert ("set_property", item_path(0)) in paths  # made visible
    assert ("set_transform", handle_path(1)) in paths  # from 0 (no trial) to -0.02
    # nothing changed → nothing sent
    assert scene.update(frame) == []
    frame["hands"] = [0.2, -0.02]
    again = _decode(scene.update(frame))
    assert [(c["type"], c["path"]) for c in again] == [("set_transform", handle_path(0))]
    m = again[0]["matrix"]
    assert m[12] == pytest.approx(0.2)
    # The trial ends: target and items disappear.
    gone = _decode(scene.update({"state": "results", "replicas": [0.2, -0.02]}))
    hidden = {c["path"] for c in gone if c["type"] == "set_property" and c["value"] is False}
    assert TARGET_PATH in hidden and item_path(0) in hidden


def test_frames_without_hands_use_replicas() -> None:
    scene = LabScene(1)
    pos = scene.positions({"trial": 1, "replicas": [0.12], "target_x": 0.0, "items": []})
    handle = pos[handle_path(0)]
    assert handle is not None and handle[0] == pytest.approx(0.12)


# -- the socket ----------------------------------------------------------------------------------


async def _lab(ws_base: str, token: str) -> tuple[ClientConnection, dict[str, Any]]:
    ws = await connect(f"{ws_base}/ws/lab", open_timeout=5)
    await ws.send(p.encode(p.Hello(p.PROTOCOL_VERSION, token, "test", "")).decode())
    first = orjson.loads(await asyncio.wait_for(ws.recv(), 5))
    return ws, first


async def _error_and_close(ws: ClientConnection) -> tuple[dict[str, Any], int | None]:
    err: dict[str, Any] = {}
    try:
        while True:
            msg = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(msg, str) and orjson.loads(msg)["type"] == "error":
                err = orjson.loads(msg)
    except ConnectionClosed as exc:
        return err, exc.rcvd.code if exc.rcvd else None


async def _collect(ws: ClientConnection, seconds: float) -> list[dict[str, Any] | bytes]:
    """Binary frames decoded to meshcat dicts; text frames as JSON dicts."""
    out: list[Any] = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        try:
            msg = await asyncio.wait_for(ws.recv(), left)
        except TimeoutError:
            break
        out.append(umsgpack.unpackb(msg) if isinstance(msg, bytes) else orjson.loads(msg))
    return out


def _objects(msgs: list[Any]) -> set[str]:
    return {m["path"] for m in msgs if m.get("type") == "set_object"}


@pytest.mark.asyncio
async def test_lab_socket_refuses_bad_tokens(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        ws, first = await _lab(srv.ws_base, "x" * 43)
        assert first == {"type": "error", "code": "auth", "message": "unknown or expired token"}
        _, code = await _error_and_close(ws)
        assert code == 1008
        # A terminal token is not a viewer's.
        ws, first = await _lab(srv.ws_base, room["tokens"]["terminals"][0])
        assert first["code"] == "auth" and "terminal" in first["message"]
        # Binary before hello, and a non-hello first message.
        ws = await connect(f"{srv.ws_base}/ws/lab")
        await ws.send(b"\x81\xa4type")
        err, code = await _error_and_close(ws)
        assert err["code"] == "malformed" and code == 1007
        ws = await connect(f"{srv.ws_base}/ws/lab")
        await ws.send(state_frame(1, 0.0))
        err, code = await _error_and_close(ws)
        assert err["code"] == "unexpected" and code == 1008


@pytest.mark.asyncio
async def test_lab_socket_is_read_only_but_answers_ping(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        ws, first = await _lab(srv.ws_base, room["tokens"]["viewer"])
        assert first["type"] == "welcome" and first["room"] == room["room"]["id"]
        await ws.send(p.encode(p.Ping(7, 1.5)).decode())
        pong = await recv_until_text(ws, "pong")
        assert pong["id"] == 7
        await ws.send(state_frame(1, 0.0))
        err, code = await _error_and_close(ws)
        assert err["code"] == "unexpected" and code == 1008


async def recv_until_text(ws: ClientConnection, kind: str) -> dict[str, Any]:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        msg = await asyncio.wait_for(ws.recv(), 5)
        if isinstance(msg, str) and (d := orjson.loads(msg))["type"] == kind:
            return dict(d)
    raise TimeoutError(kind)


@pytest.mark.asyncio
async def test_lab_replays_scene_and_streams_handle_transforms(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(
            s, users=2, condition="haptic", countdown_s=0, seconds=30, predictor="cvmp"
        )
        rid = room["room"]["id"]
        terms = [(await hello(srv.ws_base, t))[0] for t in room["tokens"]["terminals"]]
        lab1, w1 = await _lab(srv.ws_base, room["tokens"]["viewer"])
        assert w1["type"] == "welcome" and w1["users"] == 2
        scene1 = await _collect(lab1, 0.5)
        objs = _objects(scene1)
        assert {f"{handle_path(i)}/knob" for i in range(2)} <= objs
        assert all(isinstance(m, dict) for m in scene1)

        assert (await s.post(f"/api/rooms/{rid}/start", json={})).status == 200
        for c in terms:
            await recv_until(c, "start")
        got: list[Any] = []
        for k in range(30):  # 0.6 s of scripted motion
            seq = k + 1
            now = srv.hub.now()
            for i, c in enumerate(terms):
                await c.send(state_frame(seq, now, x=0.01 * k * (1 if i == 0 else -1)))
            got.extend(await _collect(lab1, 0.02))
        got.extend(await _collect(lab1, 0.2))
        xs = [
            m["matrix"][12]
            for m in got
            if isinstance(m, dict)
            and m.get("type") == "set_transform"
            and m.get("path") == handle_path(0)
        ]
        assert len(xs) >= 5, xs
        assert xs[-1] > xs[0] and max(xs) == pytest.approx(0.29, abs=0.03)
        labs = [m for m in got if isinstance(m, dict) and m.get("type") == "lab"]
        assert labs and labs[-1]["state"] == "running" and labs[-1]["trial"] == 1

        # A late viewer (a patient token) gets the same objects, and today's positions.
        lab2, w2 = await _lab(srv.ws_base, room["tokens"]["patients"][1])
        assert w2["type"] == "welcome" and w2["slot"] == 1
        scene2 = await _collect(lab2, 0.3)
        assert _objects(scene2) == objs
        late = [
            m["matrix"][12]
            for m in scene2
            if isinstance(m, dict)
            and m.get("type") == "set_transform"
            and m.get("path") == handle_path(0)
        ]
        assert late and late[0] == pytest.approx(xs[-1], abs=1e-3)

        # The room closes: both lab sockets get room_closed and a close.
        assert (await s.post(f"/api/rooms/{rid}/close", json={})).status == 200
        for lab in (lab1, lab2):
            err, code = await _error_and_close(lab)
            assert err["code"] == "room_closed" and code == 4001
