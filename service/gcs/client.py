"""The project's one ground-station client on pymavlink (asyncio, over `protocol.mavlink.link`).

It speaks to one component directly (Fathom's 191 unless told): commands with their ACK and
the STATUSTEXT reason, parameters, the mission protocol (MAVSDK's MissionRaw always addresses
the autopilot, component 1, so it cannot upload profiles to 191), and MAVLink 2 signing
(MAVSDK's Python API has no signing call). `fathom gcs` and `fathom demo` are built on it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from protocol.mavlink.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    mavlink2,
)
from protocol.mavlink.link import Link, open_link
from protocol.mavlink.mission import WireItem
from protocol.mavlink.signing import SigningGuard

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = MAV_COMP_ID_MISSIONPLANNER  # 190
VEHICLE_COMPONENT_ID = 191
STATUSTEXT_CHUNK = 50  # MAVLink 2 STATUSTEXT.text length: a shorter chunk ends a long text
MAX_OPEN_TEXTS = 16  # long texts being reassembled at once


def _names(enum: str, prefix: str) -> dict[int, str]:
    """A pymavlink enum's values by number, named without their prefix."""
    return {k: e.name.removeprefix(prefix) for k, e in mavlink2.enums[enum].items()
            if not e.name.endswith("_ENUM_END")}


RESULT_NAMES = _names("MAV_RESULT", "MAV_RESULT_")
MISSION_RESULT_NAMES = _names("MAV_MISSION_RESULT", "MAV_MISSION_")
STATES = _names("MAV_STATE", "MAV_STATE_")
MODES = {0: "off", 1: "depth-simple", 2: "depth-precise", 3: "altitude", 4: "formation"}
MISSION_STATES = {mavlink2.MISSION_STATE_NO_MISSION: "no profile",
                  mavlink2.MISSION_STATE_NOT_STARTED: "not started",
                  mavlink2.MISSION_STATE_ACTIVE: "running",
                  mavlink2.MISSION_STATE_PAUSED: "paused",
                  mavlink2.MISSION_STATE_COMPLETE: "complete"}


class VehicleAbsent(RuntimeError):
    """No heartbeat from component 191 on the link within the wait."""


class NoAnswer(RuntimeError):
    """The vehicle is there but did not answer a request in time."""


@dataclass
class CommandResult:
    """A COMMAND_ACK and the STATUSTEXT that explained a refusal (if any)."""

    result: int
    text: str = ""

    @property
    def name(self) -> str:
        """MAV_RESULT name without its prefix."""
        return RESULT_NAMES.get(self.result, str(self.result))


@dataclass
class Snapshot:
    """What `status` shows: the last heartbeat, named values and status texts."""

    heartbeat: Any = None
    values: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    mission_current: Any = None


class PymavlinkClient:
    """One ground-station session with component `component_id` (Fathom's 191 unless told:
    `fathom demo` also arms the SITL autopilot, component 1) of system `system_id`."""

    def __init__(self, url: str, system_id: int = 1, signing_key: bytes | None = None,
                 timeout_s: float = 5.0, component_id: int = VEHICLE_COMPONENT_ID,
                 heartbeat: bool = True) -> None:
        self.url, self.system_id, self.timeout_s = url, system_id, timeout_s
        self.component_id, self.heartbeat = component_id, heartbeat
        self.signing_key = signing_key
        self.link: Link | None = None
        self.snapshot = Snapshot()
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future[Any]]] = []
        self._heartbeat_task: asyncio.Task[None] | None = None
        self._heard = asyncio.Event()
        self._chunks: dict[int, dict[int, str]] = {}
        self.heartbeats_heard = 0  # the component's HEARTBEATs so far (a watch counts them)
        self.last_heard = 0.0  # monotonic time of the latest one
        self.on_text: Callable[[str], None] | None = None  # each whole STATUSTEXT, as it comes

    # -- session ---------------------------------------------------------------------------
    async def __aenter__(self) -> PymavlinkClient:
        guard = SigningGuard(self.signing_key) if self.signing_key is not None else None
        self.link = await open_link(
            self.url, source_system=GCS_SYSTEM_ID, source_component=GCS_COMPONENT_ID,
            on_message=self._on_message, signing_key=self.signing_key,
            allow_unsigned=guard.allow_unsigned if guard is not None else None)
        if self.heartbeat:  # a ground station heartbeats; a pilot's side link need not
            self._heartbeat_task = asyncio.create_task(self._heartbeats())
        return self

    def local_port(self) -> int:
        """The port this client's link bound (a `udpin:…:0` URL lets the OS pick it)."""
        addr = self.link.local_address if self.link is not None else None
        if addr is None:
            raise RuntimeError(f"{self.url}: the link has no local address")
        return addr[1]

    async def __aexit__(self, *exc: object) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
        if self.link is not None:
            await self.link.close()

    async def _heartbeats(self) -> None:
        assert self.link is not None
        await send_gcs_heartbeats(self.link)

    def _on_message(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.system_id \
                or msg.get_srcComponent() != self.component_id:
            return
        kind = msg.get_type()
        snap = self.snapshot
        if kind == "HEARTBEAT":
            snap.heartbeat = msg
            self.heartbeats_heard += 1
            self.last_heard = time.monotonic()
            self._heard.set()
        elif kind == "NAMED_VALUE_FLOAT":
            snap.values[msg.name] = msg.value
        elif kind == "STATUSTEXT":
            text = self._assemble(msg)
            if text is not None:
                snap.texts.append(text)
                if self.on_text is not None:
                    self.on_text(text)
        elif kind == "MISSION_CURRENT":
            snap.mission_current = msg
        for match, fut in list(self._waiters):
            if not fut.done() and match(msg):
                fut.set_result(msg)

    def _assemble(self, msg: Any) -> str | None:
        """A whole STATUSTEXT: MAVLink 2 splits a long one into 50-character chunks with one
        id, the last one shorter; None while its chunks are still arriving."""
        text = str(msg.text)
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            return text
        parts = self._chunks.setdefault(text_id, {})
        parts[int(getattr(msg, "chunk_seq", 0))] = text
        if len(text) >= STATUSTEXT_CHUNK:
            if len(self._chunks) > MAX_OPEN_TEXTS:  # chunks whose end never came
                self._chunks.pop(next(iter(self._chunks)))
            return None
        del self._chunks[text_id]
        return "".join(parts[k] for k in sorted(parts))

    def send(self, msg: Any) -> None:
        """Send one message on the session's link."""
        assert self.link is not None
        self.link.send(msg)

    @property
    def mav(self) -> Any:
        """The link's encoder."""
        assert self.link is not None
        return self.link.mav

    async def wait_vehicle(self) -> Any:
        """The first heartbeat of the component, or VehicleAbsent."""
        try:
            await asyncio.wait_for(self._heard.wait(), self.timeout_s)
        except TimeoutError:
            raise VehicleAbsent(f"no heartbeat from {self.system_id}/{self.component_id} on "
                                f"{self.url} "
                                f"within {self.timeout_s:g} s") from None
        return self.snapshot.heartbeat

    async def expect(self, match: Callable[[Any], bool], timeout: float,
                     send: Callable[[], None] | None = None, tries: int = 1) -> Any:
        """Wait for a message matching `match`; `send` (re)sends the request `tries` times."""
        for _ in range(max(tries, 1)):
            fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
            entry = (match, fut)
            self._waiters.append(entry)
            try:
                if send is not None:
                    send()
                return await asyncio.wait_for(fut, timeout)
            except TimeoutError:
                continue
            finally:
                self._waiters.remove(entry)
        raise NoAnswer("the vehicle did not answer")

    # -- commands --------------------------------------------------------------------------
    async def command(self, command: int, params: Sequence[float]) -> CommandResult:
        """COMMAND_LONG to 191, retried; the ACK and (for refusals) the reason text."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        texts_before = len(self.snapshot.texts)
        confirmation = 0

        def send() -> None:
            nonlocal confirmation
            self.send(self.mav.command_long_encode(self.system_id, self.component_id,
                                                   command, confirmation, *p))
            confirmation = min(confirmation + 1, 255)

        ack = await self.expect(lambda m: m.get_type() == "COMMAND_ACK"
                                and m.command == command, 1.5, send, tries=3)
        result = CommandResult(ack.result)
        if ack.result != 0:
            result.text = await self._reason(texts_before)
        return result

    async def _reason(self, texts_before: int) -> str:
        """The STATUSTEXT that explained a refusal: Fathom says it just before the ACK; other
        components may say it after, so wait a little for one when none came."""
        before_ack = self.snapshot.texts[texts_before:]
        if before_ack:
            return before_ack[-1]
        await asyncio.sleep(0.3)
        after = self.snapshot.texts[texts_before:]
        return after[0] if after else ""

    async def status(self, listen_s: float) -> Snapshot:
        """Listen for `listen_s` seconds after the first heartbeat."""
        await self.wait_vehicle()
        await asyncio.sleep(listen_s)
        return self.snapshot

    # -- parameters ------------------------------------------------------------------------
    async def param_list(self) -> dict[str, float]:
        """Every parameter of 191, by name (in index order)."""
        got: dict[int, tuple[str, float]] = {}
        count: list[int] = []

        def collect(m: Any) -> bool:
            if m.get_type() != "PARAM_VALUE":
                return False
            got[m.param_index] = (m.param_id, m.param_value)
            count[:] = [m.param_count]
            return bool(len(got) >= m.param_count)

        await self.expect(collect, 3.0, lambda: self.send(
            self.mav.param_request_list_encode(self.system_id, self.component_id)), tries=2)
        missing = [i for i in range(count[0]) if i not in got] if count else []
        for index in missing:  # lost on the way: read them one by one
            m = await self.expect(self._param_index_is(index), 1.0,
                                  self._read_index(index), tries=3)
            got[index] = (m.param_id, m.param_value)
        return dict(got[i] for i in sorted(got))

    async def param_get(self, name: str) -> float:
        """One parameter by name."""
        m = await self.expect(
            lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 1.5,
            lambda: self.send(self.mav.param_request_read_encode(
                self.system_id, self.component_id, name.encode("ascii"), -1)), tries=3)
        return float(m.param_value)

    async def param_set(self, name: str, value: float) -> tuple[float, str]:
        """Set a parameter; (the echoed value, the vehicle's STATUSTEXT about it)."""
        texts_before = len(self.snapshot.texts)
        m = await self.expect(
            lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 1.5,
            lambda: self.send(self.mav.param_set_encode(
                self.system_id, self.component_id, name.encode("ascii"), value, 9)),
            tries=3)
        await asyncio.sleep(0.2)
        new = [t for t in self.snapshot.texts[texts_before:] if name in t]
        return float(m.param_value), (new[-1] if new else "")

    # -- profiles --------------------------------------------------------------------------
    async def upload(self, items: Sequence[WireItem]) -> tuple[int, str]:
        """Upload a mission to 191; (MAV_MISSION_RESULT, reason text)."""
        texts_before = len(self.snapshot.texts)
        sent_count = False

        def is_reply(m: Any) -> bool:
            return m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") \
                and m.target_system == GCS_SYSTEM_ID

        def send_count() -> None:
            nonlocal sent_count
            sent_count = True
            self.send(self.mav.mission_count_encode(self.system_id, self.component_id,
                                                    len(items), 0))

        reply = await self.expect(is_reply, 2.0, send_count, tries=3)
        deadline = time.monotonic() + 10.0 + 0.5 * len(items)
        while reply.get_type() != "MISSION_ACK":
            if time.monotonic() > deadline:
                raise NoAnswer("profile upload did not finish")
            it = items[reply.seq] if 0 <= reply.seq < len(items) else None
            if it is None:
                raise NoAnswer(f"vehicle asked for item {reply.seq} of {len(items)}")

            def send_item(it: WireItem = it) -> None:
                self.send(self.mav.mission_item_int_encode(
                    self.system_id, self.component_id, it.seq, it.frame, it.command, 0,
                    it.autocontinue, it.param1, 0, 0, 0, it.x, it.y, it.z, 0))

            reply = await self.expect(is_reply, 5.0, send_item, tries=1)
        if reply.type != 0:
            return int(reply.type), await self._reason(texts_before)
        new = self.snapshot.texts[texts_before:]
        return int(reply.type), (new[-1] if new else "")

    @staticmethod
    def _param_index_is(index: int) -> Callable[[Any], bool]:
        """Matches the PARAM_VALUE of one index."""
        return lambda m: bool(m.get_type() == "PARAM_VALUE" and m.param_index == index)

    def _read_index(self, index: int) -> Callable[[], None]:
        """Sends PARAM_REQUEST_READ for one index."""
        return lambda: self.send(self.mav.param_request_read_encode(
            self.system_id, self.component_id, b"", index))

    @staticmethod
    def _mission_item_is(seq: int) -> Callable[[Any], bool]:
        """Matches the MISSION_ITEM_INT of one seq."""
        return lambda m: bool(m.get_type() == "MISSION_ITEM_INT" and m.seq == seq)

    def _request_item(self, seq: int) -> Callable[[], None]:
        """Sends MISSION_REQUEST_INT for one seq."""
        return lambda: self.send(self.mav.mission_request_int_encode(
            self.system_id, self.component_id, seq, 0))

    async def download(self) -> list[Any]:
        """The mission items 191 holds."""
        count = await self.expect(
            lambda m: m.get_type() == "MISSION_COUNT", 1.5,
            lambda: self.send(self.mav.mission_request_list_encode(
                self.system_id, self.component_id, 0)), tries=3)
        items = []
        for seq in range(count.count):
            items.append(await self.expect(self._mission_item_is(seq), 1.5,
                                           self._request_item(seq), tries=3))
        self.send(self.mav.mission_ack_encode(self.system_id, self.component_id, 0, 0))
        return items


async def send_gcs_heartbeats(link: Link, period_s: float = 1.0) -> None:
    """A ground station's HEARTBEAT every `period_s`, until cancelled: udpout peers learn us
    from it, and the service's GCS-lost watch is fed by it."""
    while True:
        link.send(link.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                            MAV_STATE_ACTIVE))
        await asyncio.sleep(period_s)


def describe_heartbeat(hb: Any) -> str:
    """One line for a Fathom HEARTBEAT."""
    if hb is None:
        return "no heartbeat"
    state = STATES.get(hb.system_status, str(hb.system_status))
    engaged = "engaged" if hb.system_status == MAV_STATE_ACTIVE else "disengaged"
    return f"mode {MODES.get(hb.custom_mode, hb.custom_mode)}, {engaged} ({state})"


def fmt_value(v: float) -> str:
    """A named value for display."""
    return "nan" if not math.isfinite(v) else f"{v:.3f}"
