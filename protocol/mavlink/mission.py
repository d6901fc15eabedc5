"""Mission-protocol server of component 191: reference profiles up, down, cleared, run.

Only mission type 0 addressed to our component is served (uploads to the autopilot on the
same link are not ours and are ignored). Items are `MAV_CMD_NAV_LOITER_TIME` or
`MAV_CMD_NAV_WAYPOINT`, z in the item's frame (GLOBAL_RELATIVE_ALT = −depth, GLOBAL_TERRAIN_ALT
= altitude above the floor, LOCAL_NED = depth), param1 = hold time s. A seq-0 item in a
GLOBAL frame is the ArduPilot home item and is ignored. `MAV_CMD_USER_2` is the formation item
(docs/formation.md): param1 hold s, param2 the leader's position in `[formation].fleet` (0:
keep the leader), z the offset (m), any frame. An upload is staged and only replaces
the profile when every item arrived and passed the checks; a timeout, a wrong sequence number
or a bad item leaves the previous profile intact. The profile runs in the service's tick
through `ProfileControl`; MAV_CMD_MISSION_START and MAV_CMD_DO_PAUSE_CONTINUE arrive through
the command dispatch (`command()`).

Durable before acknowledged, as the parameters are: with a store (`<state_dir>/profile.json`,
written by the parameters' `Persister` — atomic, fsync'd, a last-good copy, off the loop) a
complete upload, or a clear, is on disk before it takes effect and before its MISSION_ACK
ACCEPTED; a write that fails is MISSION_ACK ERROR with the reason, the previous profile in
force and on disk. `restore()` loads the stored profile at start (READY, not running), each
item checked again against the limits in force; one that no longer passes drops the whole
profile, loudly.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from config.settings import Settings
from config.state import state_dir
from config.types import Severity
from protocol.mavlink.control_port import Refusal, VehicleControl
from protocol.mavlink.dialect import (
    MAV_CMD_DO_PAUSE_CONTINUE,
    MAV_CMD_DO_SET_MISSION_CURRENT,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_WAYPOINT,
    MAV_CMD_USER_2,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    MAV_FRAME_LOCAL_NED,
    MAV_MISSION_ACCEPTED,
    MAV_MISSION_DENIED,
    MAV_MISSION_ERROR,
    MAV_MISSION_INVALID_PARAM1,
    MAV_MISSION_INVALID_PARAM2,
    MAV_MISSION_INVALID_PARAM7,
    MAV_MISSION_INVALID_SEQUENCE,
    MAV_MISSION_OPERATION_CANCELLED,
    MAV_MISSION_TYPE_MISSION,
    MAV_MISSION_UNSUPPORTED,
    MAV_MISSION_UNSUPPORTED_FRAME,
)
from protocol.mavlink.params import Persister, read_persisted

log = logging.getLogger("fathom.mission")

HOME_FRAMES = (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT)
ITEM_COMMANDS = (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME, MAV_CMD_USER_2)
FORMATION_ITEM = MAV_CMD_USER_2  # param1 hold s, param2 leader position (0 keep), z offset m
LEADER_MAX = 64  # [formation].leader's range


ITEM_TIMEOUT_S = 1.5  # wait this long for a requested item before asking again
ITEM_RETRIES = 4  # requests per item before the upload is abandoned
CURRENT_PERIOD_S = 1.0  # MISSION_CURRENT is repeated at this period
MAX_ITEMS = 500
PROFILE_FILE = "profile.json"


def default_profile_file(settings: Settings) -> Path:
    """Where the uploaded profile persists: `<state_dir>/profile.json`."""
    return state_dir(settings) / PROFILE_FILE


@dataclass(frozen=True)
class WireItem:
    """One uploaded mission item as it came (kept for download) and what it means."""

    seq: int
    frame: int
    command: int
    param1: float
    x: int
    y: int
    z: float
    autocontinue: int = 1
    home: bool = False
    param2: float = 0.0  # the formation item's leader (older stored profiles lack it)


# (frame, value, hold s) of a target item; ("formation", offset, hold s, leader) of a formation
RawItem = tuple[str, float, float] | tuple[str, float, float, int]


class ProfileControl(Protocol):
    """The service's profile runner, as the mission server drives it."""

    def load(self, items: Sequence[RawItem]) -> None:
        """Replace the profile with (frame, value, hold_s) items."""

    def start(self, first: int = 0) -> str | None:
        """Run from item `first`; a refusal reason or None."""

    def pause(self) -> str | None:
        """Hold where the reference is."""

    def resume(self) -> str | None:
        """Continue the current item."""

    def set_current(self, index: int) -> str | None:
        """Make item `index` current."""

    def progress(self) -> Any:
        """An object with `state` (.value str), `current`, `total`, `reached` (tuple)."""


def item_target(frame: int, z: float) -> tuple[Literal["depth", "altitude"], float] | None:
    """The (frame, value) an item's z means, or None for a frame we do not take."""
    if frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return "depth", -z
    if frame in (MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
        return "altitude", z
    if frame == MAV_FRAME_LOCAL_NED:
        return "depth", z
    return None


TargetCheck = Callable[[Literal["depth", "altitude"], float], Refusal | None]


def item_problem(item: WireItem, target_refusal: TargetCheck) -> tuple[int, str] | None:
    """Why an item cannot be flown: (MAV_MISSION_RESULT, text), or None when it is good.

    Its target gets the same bounds as the same target commanded (`target_refusal`, the
    vehicle's own check), so a value no command may set cannot enter through a profile."""
    if item.command not in ITEM_COMMANDS:
        return MAV_MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} unsupported"
    if not math.isfinite(item.param1) or item.param1 < 0.0:
        return MAV_MISSION_INVALID_PARAM1, f"item {item.seq}: hold {item.param1} invalid"
    if item.command == FORMATION_ITEM:
        lead = item.param2
        if not (math.isfinite(lead) and lead == round(lead) and 0 <= lead <= LEADER_MAX):
            return MAV_MISSION_INVALID_PARAM2, f"item {item.seq}: leader {lead:g} invalid"
        if not (math.isfinite(item.z) and abs(item.z) <= 1000.0):
            return MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: offset {item.z:g} invalid"
        return None
    target = item_target(item.frame, item.z)
    if target is None:
        return MAV_MISSION_UNSUPPORTED_FRAME, f"item {item.seq}: frame {item.frame} unsupported"
    frame, value = target
    refusal = target_refusal(frame, value)
    if refusal is not None:
        return MAV_MISSION_INVALID_PARAM7, f"item {item.seq}: {refusal.text}"
    return None


def profile_items(items: Sequence[WireItem]) -> list[RawItem]:
    """The runner's (frame, value, hold_s) list of checked wire items (home skipped)."""
    out: list[RawItem] = []
    for it in items:
        if it.home:
            continue
        if it.command == FORMATION_ITEM:  # ("formation", offset, hold, leader)
            out.append(("formation", float(it.z), float(it.param1), int(it.param2)))
            continue
        target = item_target(it.frame, it.z)
        assert target is not None
        out.append((target[0], target[1], float(it.param1)))
    return out


@dataclass
class _Upload:
    """An upload in progress: from whom, how many, what has arrived."""

    count: int
    sysid: int
    compid: int
    items: list[WireItem]
    asked_at: float
    tries: int = 1


class MissionServer:
    """MISSION_* messages for component 191 and the profile commands."""

    def __init__(self, mav: Any, send: Callable[[Any], None], control: VehicleControl,
                 profile: ProfileControl, system_id: int = 1, component_id: int = 191,
                 store: Persister | None = None) -> None:
        self.mav, self.send, self.control, self.profile = mav, send, control, profile
        self.system_id, self.component_id = system_id, component_id
        self.store = store  # None: the profile lives in memory only (tools, tests)
        self.saving = False  # a profile (or a clear) is being written
        self.items: list[WireItem] = []  # the profile in force, as uploaded
        self.upload: _Upload | None = None
        self.failed_uploads = 0
        self._last_current: tuple[int, str] | None = None
        self._current_sent_at = -math.inf
        self._reached_sent = 0
        self._last_note = ""

    # -- helpers ---------------------------------------------------------------------------
    @property
    def offset(self) -> int:
        """Mission seq of profile item 0 (1 when a home item sits at seq 0)."""
        return 1 if self.items and self.items[0].home else 0

    def _for_us(self, msg: Any) -> bool:
        return bool(msg.target_system == self.system_id
                    and msg.target_component == self.component_id)

    def _type_ok(self, msg: Any) -> bool:
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type == MAV_MISSION_TYPE_MISSION:
            return True
        self._ack(msg.get_srcSystem(), msg.get_srcComponent(), MAV_MISSION_UNSUPPORTED,
                  mission_type)
        return False

    def _ack(self, sysid: int, compid: int, result: int, mission_type: int = 0) -> None:
        self.send(self.mav.mission_ack_encode(sysid, compid, result, mission_type))

    def _say(self, text: str, severity: int = Severity.WARNING) -> None:
        self.control.status_text(text, severity)  # a longer text goes out in chunks

    def _request(self, up: _Upload, now: float) -> None:
        up.asked_at = now
        self.send(self.mav.mission_request_int_encode(up.sysid, up.compid, len(up.items), 0))

    def _fail(self, up: _Upload, result: int, text: str) -> None:
        self.upload = None
        self.failed_uploads += 1
        self._say(text)  # before the ACK, so a GCS holds the reason when the ACK lands
        self._ack(up.sysid, up.compid, result)  # the previous profile stays in force

    # -- messages --------------------------------------------------------------------------
    def handle(self, msg: Any, now: float) -> bool:
        """Serve one mission message; True when it was one for us."""
        kind = msg.get_type()
        handler = {
            "MISSION_COUNT": self._count,
            "MISSION_ITEM_INT": self._item,
            "MISSION_ITEM": self._item,
            "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST_INT": self._download_item,
            "MISSION_REQUEST": self._download_item,
            "MISSION_CLEAR_ALL": self._clear,
            "MISSION_SET_CURRENT": self._set_current,
            "MISSION_ACK": self._gcs_ack,
        }.get(kind)
        if handler is None or not self._for_us(msg):
            return False
        handler(msg, now)
        return True

    def _count(self, msg: Any, now: float) -> None:
        if not self._type_ok(msg):
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.count == 0:
            self._clear(msg, now)
            return
        if msg.count > MAX_ITEMS:
            self._say(f"profile of {msg.count} items: at most {MAX_ITEMS}")
            self._ack(src, comp, MAV_MISSION_ERROR)
            return
        if self.saving:
            self._say("profile upload refused: the last one is being saved")
            self._ack(src, comp, MAV_MISSION_DENIED)
            return
        busy = self.upload
        if busy is not None and (busy.sysid, busy.compid) != (src, comp):
            self._say(f"profile upload from {src}/{comp} refused: another in progress")
            self._ack(src, comp, MAV_MISSION_DENIED)  # one upload at a time; its owner may
            return  # restart it by sending MISSION_COUNT again
        self.upload = _Upload(msg.count, src, comp, [], now)
        self._request(self.upload, now)

    def _item(self, msg: Any, now: float) -> None:
        up = self.upload
        if up is None or (msg.get_srcSystem(), msg.get_srcComponent()) != (up.sysid, up.compid):
            return
        if getattr(msg, "mission_type", 0) != MAV_MISSION_TYPE_MISSION:
            return
        expected = len(up.items)
        if msg.seq < expected:  # a duplicate of one we have: ask again for the one we need
            self._request(up, now)
            return
        if msg.seq > expected:
            self._fail(up, MAV_MISSION_INVALID_SEQUENCE,
                       f"upload failed: got item {msg.seq}, expected {expected}")
            return
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            x, y = int(msg.x * 1e7), int(msg.y * 1e7)
        item = WireItem(msg.seq, msg.frame, msg.command, float(msg.param1), int(x), int(y),
                        float(msg.z), msg.autocontinue,
                        home=msg.seq == 0 and msg.frame in HOME_FRAMES,
                        param2=float(msg.param2))
        if not item.home:
            problem = item_problem(item, self.control.target_refusal)
            if problem is not None:
                self._fail(up, problem[0], "upload refused: " + problem[1])
                return
        up.items.append(item)
        up.tries = 1
        if len(up.items) < up.count:
            self._request(up, now)
            return
        self._commit(up)

    def _commit(self, up: _Upload) -> None:
        self.upload = None
        if not profile_items(up.items):
            self._say("upload refused: no items besides home")
            self._ack(up.sysid, up.compid, MAV_MISSION_ERROR)
            self.failed_uploads += 1
            return
        self._save(up.items, lambda why: self._committed(up, why))

    def _save(self, items: list[WireItem], done: Callable[[str | None], None]) -> None:
        """Write `items` as the stored profile, then `done(None)`, or `done(why)`."""
        if self.store is None:
            done(None)
            return
        self.saving = True

        def written(why: str | None) -> None:
            self.saving = False
            done(why)

        self.store.submit({"items": [dataclasses.asdict(it) for it in items]}, written)

    def _committed(self, up: _Upload, why: str | None) -> None:
        if why is not None:  # not on disk: not in force either, the previous one stays
            self.failed_uploads += 1
            self._say(f"upload refused: not saved ({why})")
            self._ack(up.sysid, up.compid, MAV_MISSION_ERROR)
            return
        self._install(up.items)
        self._ack(up.sysid, up.compid, MAV_MISSION_ACCEPTED)
        self._say(self._loaded_text(), Severity.INFO)

    def _install(self, items: list[WireItem]) -> None:
        self.items = items
        self.profile.load(profile_items(items))
        self._reached_sent = 0
        self._last_current = None

    def _loaded_text(self) -> str:
        home = " (home at seq 0 ignored)" if self.offset else ""
        return f"profile of {len(self.items) - self.offset} items loaded{home}"

    def restore(self) -> None:
        """Load the stored profile (at start): READY, each item checked again."""
        if self.store is None:
            return
        values, source = read_persisted(self.store.path)
        if source and source != str(self.store.path):
            log.warning("profile restored from %s", source)
        raw = values.get("items", [])
        try:
            if not isinstance(raw, list):
                raise TypeError(f"items is {type(raw).__name__}, not a list")
            items = [WireItem(**entry) for entry in raw]
            problems = [p for it in items if not it.home
                        and (p := item_problem(it, self.control.target_refusal)) is not None]
        except (TypeError, ValueError) as exc:
            log.warning("%s: stored profile unreadable, not loaded: %s", self.store.path, exc)
            return
        if problems:
            log.warning("%s: stored profile not loaded: %s", self.store.path, problems[0][1])
            return
        if profile_items(items):
            self._install(items)
            log.info("%s restored from %s", self._loaded_text(), self.store.path)

    def _request_list(self, msg: Any, now: float) -> None:
        if not self._type_ok(msg):
            return
        self.send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                len(self.items), 0))

    def _download_item(self, msg: Any, now: float) -> None:
        if getattr(msg, "mission_type", 0) != MAV_MISSION_TYPE_MISSION:
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if not 0 <= msg.seq < len(self.items):
            self._ack(src, comp, MAV_MISSION_INVALID_SEQUENCE)
            return
        it = self.items[msg.seq]
        current = 1 if msg.seq == self.offset + self.profile.progress().current else 0
        if msg.get_type() == "MISSION_REQUEST":
            self.send(self.mav.mission_item_encode(
                src, comp, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, 0, 0, it.x / 1e7, it.y / 1e7, it.z, 0))
        else:
            self.send(self.mav.mission_item_int_encode(
                src, comp, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, 0, 0, it.x, it.y, it.z, 0))

    def _gcs_ack(self, msg: Any, now: float) -> None:
        """The end of a download (nothing to do) or a GCS cancelling our upload."""
        up = self.upload
        if up is not None and msg.get_srcSystem() == up.sysid and msg.type != 0:
            self.upload = None
            self.failed_uploads += 1
            self._say("upload cancelled by the ground station")

    def _clear(self, msg: Any, now: float) -> None:
        if not self._type_ok(msg):
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.saving:
            self._say("clear refused: a profile is being saved")
            self._ack(src, comp, MAV_MISSION_DENIED)
            return
        self.upload = None

        def cleared(why: str | None) -> None:
            if why is not None:
                self._say(f"clear refused: not saved ({why})")
                self._ack(src, comp, MAV_MISSION_ERROR)
                return
            self._install([])
            self._ack(src, comp, MAV_MISSION_ACCEPTED)
            self._say("profile cleared", Severity.INFO)

        self._save([], cleared)

    def _set_current(self, msg: Any, now: float) -> None:
        index = max(msg.seq - self.offset, 0)
        refusal = self.profile.set_current(index)
        if refusal is not None:
            self._say("set current refused: " + refusal)
        self._send_current(now)

    # -- commands from the dispatch ---------------------------------------------------------
    COMMANDS = (MAV_CMD_MISSION_START, MAV_CMD_DO_PAUSE_CONTINUE,
                MAV_CMD_DO_SET_MISSION_CURRENT)

    def command(self, command: int, params: Sequence[float], now: float) -> Refusal | None:
        """MAV_CMD_MISSION_START (param1 first seq) / MAV_CMD_DO_PAUSE_CONTINUE (param1
        0 pause, 1 continue) / MAV_CMD_DO_SET_MISSION_CURRENT (param1 seq): None when
        accepted, else the refusal for the COMMAND_ACK."""
        if command == MAV_CMD_MISSION_START:
            first = int(params[0]) if params and math.isfinite(params[0]) else 0
            first = max(first - self.offset, 0)
            why = self.profile.start(first)
            if why is None:
                self._reached_sent = 0
                self._say("profile started", Severity.INFO)
        elif command == MAV_CMD_DO_PAUSE_CONTINUE:
            p1 = params[0] if params else math.nan
            if p1 == 0:
                why = self.profile.pause()
                text = "profile paused"
            elif p1 == 1:
                why = self.profile.resume()
                text = "profile continued"
            else:
                return Refusal("denied", "pause/continue: param1 must be 0 or 1")
            if why is None:
                self._say(text, Severity.INFO)
        elif command == MAV_CMD_DO_SET_MISSION_CURRENT:
            p1 = params[0] if params else math.nan
            if not math.isfinite(p1) or p1 < 0 or p1 != int(p1):
                return Refusal("denied", "set current: param1 must be a mission seq")
            why = self.profile.set_current(max(int(p1) - self.offset, 0))
            if why is not None:
                return Refusal("denied", f"set current: {why}")
        else:
            return Refusal("unsupported", f"command {command} unsupported")
        self._send_current(now)
        return None if why is None else Refusal("temporarily_rejected", why)

    # -- progress --------------------------------------------------------------------------
    def _send_current(self, now: float) -> None:
        prog = self.profile.progress()
        total = len(self.items)
        seq = min(self.offset + prog.current, max(total - 1, 0))
        state = {"empty": 1, "ready": 2, "running": 3, "paused": 4, "done": 5}.get(
            prog.state.value, 0)
        self.send(self.mav.mission_current_encode(seq, total, state, 0))
        self._last_current = (seq, prog.state.value)
        self._current_sent_at = now

    def poll(self, now: float) -> None:
        """Per tick: upload timeouts and retries, MISSION_CURRENT and MISSION_ITEM_REACHED."""
        up = self.upload
        if up is not None and now - up.asked_at >= ITEM_TIMEOUT_S:
            if up.tries >= ITEM_RETRIES:
                self._fail(up, MAV_MISSION_OPERATION_CANCELLED,
                           f"upload timed out at item {len(up.items)}")
            else:
                up.tries += 1
                self._request(up, now)
        prog = self.profile.progress()
        for index in prog.reached[self._reached_sent:]:
            self.send(self.mav.mission_item_reached_encode(self.offset + index))
            self._say(f"profile item {self.offset + index} reached", Severity.INFO)
        self._reached_sent = len(prog.reached)
        if prog.state.value == "done" and self._last_current is not None \
                and self._last_current[1] != "done":
            self._say(f"profile complete: {prog.total} items", Severity.INFO)
        note = getattr(prog, "note", "")
        if note and note != self._last_note:
            self._say(f"profile paused at item {self.offset + prog.current}: {note}")
        self._last_note = note
        seq = min(self.offset + prog.current, max(len(self.items) - 1, 0))
        if (seq, prog.state.value) != self._last_current \
                or now - self._current_sent_at >= CURRENT_PERIOD_S:
            self._send_current(now)
