"""The 3D lab view's scene: meshcat commands for one room, for one viewer. Sans-IO.

meshcat's Python ``Visualizer`` would start a tornado server on every interface, so it is never
created here. Only meshcat's command classes are used: each command is lowered to a dict and sent
as one binary frame of ``umsgpack.packb(cmd.lower())`` — exactly what meshcat's own server
forwards to its viewers — and ``clients/web/js/lab.js`` feeds each frame to
``viewer.handle_command_bytearray``. The socket that streams it is ``server.lab_view``.

The scene (world z up, metres): one row per terminal along y, each a rail along x (±0.30 m), its
handle (``hands[i]``) and its box replica O_i (``replicas[i]``) hovering above it; a translucent
gate across all rows at the target; the falling items of each game above the rows it spans.

:class:`LabScene` is one per connection: :meth:`LabScene.replay` is the whole scene for a viewer
that just joined (meshcat's server kept a tree and replayed it; we rebuild it), and
:meth:`LabScene.update` turns a ``Room.view_frame`` into the commands that changed since the last
call, so an idle room costs nothing on the wire.
"""

from __future__ import annotations

import math
import uuid
import warnings
from typing import Any

import numpy as np
import umsgpack

with warnings.catch_warnings():
    # Importing meshcat imports its zmq/tornado server module too (never started here), which
    # warns about a pyzmq deprecation on every run.
    warnings.simplefilter("ignore", DeprecationWarning)
    from meshcat import commands as mc  # type: ignore[import-untyped]
    from meshcat import geometry as mg
    from meshcat.path import Path as McPath  # type: ignore[import-untyped]
from numpy.typing import NDArray

from game.catching import CatchSpec
from game.params import RAIL_HALF_LENGTH_M, WorldParams

ROOT = "/haptinet"
#: Rows (one per terminal) this far apart along y: wide enough for a box, close enough to compare.
ROW_SPACING_M = 0.20
RAIL_LENGTH_M = 2 * RAIL_HALF_LENGTH_M + 0.06  # end stops beyond the travel
RAIL_SIZE_M = (RAIL_LENGTH_M, 0.035, 0.02)
RAIL_Z_M = 0.01
HANDLE_HEIGHT_M = 0.07
HANDLE_RADIUS_M = 0.014
HANDLE_Z_M = RAIL_Z_M + RAIL_SIZE_M[2] / 2 + HANDLE_HEIGHT_M / 2
_SPEC = CatchSpec()
BOX_SIZE_M = (2 * WorldParams.box_half_width_m, 0.06, 2 * _SPEC.box_half_height_m)
#: The replica sits just above its handle, so that both stay visible when they coincide.
BOX_Z_M = HANDLE_Z_M + HANDLE_HEIGHT_M / 2 + 0.012 + BOX_SIZE_M[2] / 2
BOX_TOP_Z_M = BOX_Z_M + BOX_SIZE_M[2] / 2
ITEM_RADIUS_M = _SPEC.item_radius_m
#: A game rarely has more than one item falling (1.5 s apart, 0.63 s fall); spares cost nothing.
ITEMS_PER_GAME = 4
TARGET_HEIGHT_M = 0.42
#: Positions closer than this to what the viewer already has are not re-sent (0.1 mm).
EPS_M = 1e-4
#: Overlay text at most this often (its clock ticks every frame; the eye needs far less).
OVERLAY_PERIOD_S = 0.25

SLOT_COLORS = (0x1F77B4, 0xFF7F0E, 0x2CA02C, 0xD62728, 0x9467BD, 0x8C564B)
RAIL_COLOR = 0xB0B7BF
HANDLE_COLOR = 0x30343A
TARGET_COLOR = 0x22C55E
ITEM_COLOR = 0xF5B301
#: The camera in meshcat's "rotated" frame (three.js y up): world (x, −z, y) ↔ rotated (x, y, z).
CAMERA_WORLD_M = (0.0, -0.55, 0.55)
#: The scene sits this far below the world origin so that meshcat's orbit controls (which turn
#: about the origin) turn about the middle of the rigs.
SCENE_Z_M = -0.12
TABLE_COLOR = 0xDDE3EA

Command = Any  # meshcat's command classes (untyped)


def encode(cmd: Command) -> bytes:
    """One meshcat command as the binary frame its viewer decodes."""
    data: bytes = umsgpack.packb(cmd.lower())
    return data


def translation(x: float, y: float = 0.0, z: float = 0.0) -> NDArray[np.float64]:
    """A 4×4 float64 homogeneous transform (meshcat's SetTransform sends it column-major)."""
    m = np.eye(4, dtype=np.float64)
    m[:3, 3] = (x, y, z)
    return m


def _rot_x_90() -> NDArray[np.float64]:
    # Cylinders are along three.js's y; a handle stands along the world's z.
    m = np.eye(4, dtype=np.float64)
    m[1:3, 1:3] = ((0.0, -1.0), (1.0, 0.0))
    return m


def _named(obj: Any, path: str, part: str) -> Any:
    # meshcat gives every element a random uuid1; names derived from the path make the scene
    # byte-identical for every viewer (and leak nothing about the host).
    obj.uuid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"haptinet-lab:{path}:{part}"))
    return obj


def _mesh(path: str, geom: Any, color: int, opacity: float = 1.0) -> Command:
    geom = _named(geom, path, "geometry")
    mat = _named(mg.MeshLambertMaterial(color=color, opacity=opacity), path, "material")
    return mc.SetObject(_named(mg.Mesh(geom, mat), path, "object"), path=_path(path))


def _path(path: str) -> Any:
    return McPath(tuple(s for s in path.split("/") if s))


def row_y(users: int, slot: int) -> float:
    """The y of terminal ``slot``'s row: rows centred on y = 0, slot 0 nearest the camera."""
    return (slot - (users - 1) / 2) * ROW_SPACING_M


def terminal_path(slot: int) -> str:
    return f"{ROOT}/terminal/{slot}"


def handle_path(slot: int) -> str:
    return f"{terminal_path(slot)}/handle"


def replica_path(slot: int) -> str:
    return f"{terminal_path(slot)}/replica"


TARGET_PATH = f"{ROOT}/target"


def item_path(k: int) -> str:
    return f"{ROOT}/items/{k}"


def _finite(v: Any, default: float = 0.0) -> float:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else default


def _clamp_rail(x: float) -> float:
    # A replica may overshoot the rail a little in the physics; the drawing stays on the rail.
    lim = RAIL_LENGTH_M / 2
    return min(lim, max(-lim, x))


class LabScene:
    """The meshcat scene of one room for one viewer: what it has, and what changed."""

    def __init__(self, users: int) -> None:
        self.users = users
        self.n_items = ITEMS_PER_GAME * users  # solo phases: one game per terminal
        #: path → the position the viewer has (None: never sent).
        self._pos: dict[str, tuple[float, float, float]] = {}
        self._visible: dict[str, bool] = {}
        self._overlay: dict[str, Any] = {}
        self._overlay_s = -math.inf

    # -- the static scene ------------------------------------------------------------------------

    def objects(self) -> list[Command]:
        """Every SetObject, row transform and property of the scene (no moving-part positions)."""
        n = self.users
        cmds: list[Command] = [
            # meshcat's default scene has its own lights, grid and camera; we tune them only.
            mc.SetProperty("top_color", [0.93, 0.95, 0.97], _path("/Background")),
            mc.SetProperty("bottom_color", [0.62, 0.67, 0.74], _path("/Background")),
            mc.SetProperty("visible", False, _path("/Axes")),
            mc.SetProperty("visible", False, _path("/Grid")),
            mc.SetProperty(
                "position",
                [CAMERA_WORLD_M[0], CAMERA_WORLD_M[2], -CAMERA_WORLD_M[1]],
                _path("/Cameras/default/rotated/<object>"),
            ),
        ]
        cmds.append(mc.SetTransform(translation(0.0, 0.0, SCENE_Z_M), _path(ROOT)))
        table = f"{ROOT}/table"  # a bench top under the rigs, so depth reads at a glance
        depth = (n - 1) * ROW_SPACING_M + 0.25
        cmds.append(_mesh(table, mg.Box([RAIL_LENGTH_M + 0.2, depth, 0.01]), TABLE_COLOR))
        cmds.append(mc.SetTransform(translation(0.0, 0.0, -0.005), _path(table)))
        for i in range(n):
            color = SLOT_COLORS[i % len(SLOT_COLORS)]
            cmds.append(
                mc.SetTransform(translation(0.0, row_y(n, i), 0.0), _path(terminal_path(i)))
            )
            rail = f"{terminal_path(i)}/rail"
            cmds.append(_mesh(rail, mg.Box(list(RAIL_SIZE_M)), RAIL_COLOR))
            cmds.append(mc.SetTransform(translation(0.0, 0.0, RAIL_Z_M), _path(rail)))
            stripe = f"{terminal_path(i)}/stripe"  # the slot's colour along the rail's front edge
            cmds.append(
                _mesh(stripe, mg.Box([RAIL_LENGTH_M, 0.006, RAIL_SIZE_M[2] + 0.002]), color)
            )
            cmds.append(
                mc.SetTransform(
                    translation(0.0, -RAIL_SIZE_M[1] / 2 - 0.003, RAIL_Z_M), _path(stripe)
                )
            )
            knob = f"{handle_path(i)}/knob"
            cmds.append(_mesh(knob, mg.Cylinder(HANDLE_HEIGHT_M, HANDLE_RADIUS_M), HANDLE_COLOR))
            cmds.append(mc.SetTransform(_rot_x_90(), _path(knob)))
            cmds.append(_mesh(f"{replica_path(i)}/box", mg.Box(list(BOX_SIZE_M)), color, 0.9))
        span = (n - 1) * ROW_SPACING_M + BOX_SIZE_M[1] + 0.06
        cmds.append(
            _mesh(f"{TARGET_PATH}/gate", mg.Box([0.004, span, TARGET_HEIGHT_M]), TARGET_COLOR, 0.25)
        )
        cmds.append(
            mc.SetTransform(
                translation(0.0, 0.0, TARGET_HEIGHT_M / 2), _path(f"{TARGET_PATH}/gate")
            )
        )
        for k in range(self.n_items):
            cmds.append(_mesh(f"{item_path(k)}/ball", mg.Sphere(ITEM_RADIUS_M), ITEM_COLOR))
        return cmds

    def replay(self, frame: dict[str, Any] | None = None) -> list[bytes]:
        """The whole scene for a viewer that just joined: objects, then the latest positions."""
        self._pos.clear()
        self._visible.clear()
        self._overlay = {}
        self._overlay_s = -math.inf
        out = [encode(c) for c in self.objects()]
        out.extend(self.update(frame or {}, force=True))
        return out

    # -- what moves ------------------------------------------------------------------------------

    def positions(self, frame: dict[str, Any]) -> dict[str, tuple[float, float, float] | None]:
        """Where each moving part is for a view frame (None: hidden)."""
        n = self.users
        running = "trial" in frame
        replicas = list(frame.get("replicas") or [])
        hands = list(frame.get("hands") or replicas)
        target = _finite(frame.get("target_x"))
        out: dict[str, tuple[float, float, float] | None] = {}
        for i in range(n):
            hx = _clamp_rail(_finite(hands[i] if i < len(hands) else None))
            bx = _clamp_rail(_finite(replicas[i] if i < len(replicas) else None, hx))
            out[handle_path(i)] = (hx, 0.0, HANDLE_Z_M)
            out[replica_path(i)] = (bx, 0.0, BOX_Z_M)
        out[TARGET_PATH] = (target, 0.0, 0.0) if running else None
        k = 0
        for game in _games(frame, n) if running else []:
            slots = [s for s in game.get("slots", []) if isinstance(s, int) and 0 <= s < n]
            gy = sum(row_y(n, s) for s in slots) / len(slots) if slots else 0.0
            for it in game.get("items") or []:
                if k >= self.n_items or not isinstance(it, list | tuple) or len(it) < 2:
                    continue
                z = BOX_TOP_Z_M + ITEM_RADIUS_M + max(0.0, _finite(it[1]))
                out[item_path(k)] = (_finite(it[0]), gy, z)
                k += 1
        for j in range(k, self.n_items):
            out[item_path(j)] = None
        return out

    def update(self, frame: dict[str, Any], force: bool = False) -> list[bytes]:
        """The commands that bring the viewer from what it has to ``frame``."""
        out: list[bytes] = []
        for path, pos in self.positions(frame).items():
            visible = pos is not None
            if force or self._visible.get(path) != visible:
                self._visible[path] = visible
                out.append(encode(mc.SetProperty("visible", visible, _path(path))))
            if pos is None:
                continue
            old = self._pos.get(path)
            if (
                force
                or old is None
                or max(abs(a - b) for a, b in zip(pos, old, strict=True)) > EPS_M
            ):
                self._pos[path] = pos
                out.append(encode(mc.SetTransform(translation(*pos), _path(path))))
        return out

    def overlay(self, frame: dict[str, Any], now_s: float) -> dict[str, Any] | None:
        """The overlay's ``lab`` message when it changed (rate-limited), else None."""
        games = _games(frame, self.users) if "trial" in frame else []
        msg: dict[str, Any] = {
            "type": "lab",
            "state": frame.get("state", ""),
            "phase": frame.get("phase"),
            "condition": frame.get("condition"),
            "trial": frame.get("trial"),
            "game_t": round(_finite(frame.get("game_t")), 1) if "trial" in frame else None,
            "seconds": frame.get("seconds"),
            "scores": [
                round(_finite(g.get("score"), _finite(frame.get("score"))), 1) for g in games
            ],
            "caught": sum(int(_finite(g.get("caught"))) for g in games) if games else None,
            "dropped": sum(int(_finite(g.get("dropped"))) for g in games) if games else None,
            "users": self.users,
            # The legend's colours come from here so that the page and the scene never disagree.
            "colors": [f"#{SLOT_COLORS[i % len(SLOT_COLORS)]:06x}" for i in range(self.users)],
        }
        if msg == self._overlay:
            return None
        structural = {k: v for k, v in msg.items() if k != "game_t"} != {
            k: v for k, v in self._overlay.items() if k != "game_t"
        }
        if not structural and now_s - self._overlay_s < OVERLAY_PERIOD_S:
            return None
        self._overlay = msg
        self._overlay_s = now_s
        return msg


def _games(frame: dict[str, Any], users: int) -> list[dict[str, Any]]:
    """``games`` of the frame, or the one shared game of frames that predate it."""
    games = frame.get("games")
    if isinstance(games, list):
        return [g for g in games if isinstance(g, dict)]
    return [
        {
            "slots": list(range(users)),
            "box_x": frame.get("box_x"),
            "items": frame.get("items") or [],
            "score": frame.get("score"),
            "caught": frame.get("caught"),
            "dropped": frame.get("dropped"),
        }
    ]


def scene_frames(users: int, frame: dict[str, Any] | None = None) -> list[bytes]:
    """The binary frames a new viewer of an ``users``-terminal room gets first."""
    return LabScene(users).replay(frame)
