"""`fathom gcs` on MAVSDK 4 (blocking API): status, commands and parameters of component 191.

MAVSDK runs as a GROUND_STATION component (it introduces itself as system 245, component
190). Commands go through `MavlinkDirect.send_command` (COMMAND_LONG to 191; MAVSDK
retransmits and returns the final COMMAND_ACK). Parameters use the `Param` plugin after
`select_component(191)`, which raises UNKNOWN although the selection is applied (LIBRARIES.md).
MAVSDK prints its own log lines; they are routed through `log_subscribe` and shown only with
`--verbose`. A refused parameter set is seen by MAVSDK as a value that did not stick: it
retries a few times and reports TIMEOUT; the vehicle's STATUSTEXT then says why.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from service.gcs.client import CommandResult, NoAnswer, VehicleAbsent

VEHICLE_COMPONENT_ID = 191


@dataclass
class _Inbox:
    """Messages from 191 collected on MAVSDK's thread (callbacks must not block)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    heartbeat: dict[str, Any] | None = None
    values: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)


def mavsdk_url(url: str) -> str:
    """Our link URL form (udpin:H:P) in MAVSDK's form (udpin://H:P); serial as serial://."""
    if "://" in url:
        return url
    kind, _, rest = url.partition(":")
    if kind in ("udpin", "udpout"):
        return f"{kind}://{rest}"
    if kind == "tcp":
        return f"tcpout://{rest}"
    if kind == "tcpin":
        return f"tcpin://{rest}"
    if url.startswith("/"):
        return f"serial://{url}"
    return url


class MavsdkClient:
    """One MAVSDK ground-station session with component 191 of system `system_id`."""

    def __init__(self, url: str, system_id: int = 1, timeout_s: float = 5.0,
                 verbose: bool = False) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe

        def on_log(level: Any, message: str, file: Any, line: int) -> bool:
            if verbose:
                sys.stderr.write(f"mavsdk {level.name.lower()}: {message}\n")
            return True  # handled: MAVSDK prints nothing itself

        log_subscribe(on_log)
        self.url, self.system_id, self.timeout_s = url, system_id, timeout_s
        self._config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.sdk = Mavsdk(self._config)
        self.system: Any = None
        self.direct: Any = None
        self.inbox = _Inbox()
        result = self.sdk.add_any_connection(mavsdk_url(url))
        if int(result) != 0:
            raise VehicleAbsent(f"cannot open {url}: MAVSDK connection result {result!r}")

    def close(self) -> None:
        """Release MAVSDK (no request is in flight here: every call is blocking)."""
        self.sdk.destroy()

    def __enter__(self) -> MavsdkClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_message(self, msg: Any, *_: Any) -> None:
        if msg.system_id != self.system_id or msg.component_id != VEHICLE_COMPONENT_ID:
            return
        try:
            fields = json.loads(msg.fields_json)
        except ValueError:
            return
        with self.inbox.lock:
            if msg.message_name == "HEARTBEAT":
                self.inbox.heartbeat = fields
            elif msg.message_name == "NAMED_VALUE_FLOAT":
                self.inbox.values[str(fields.get("name", ""))] = float(fields.get("value", 0))
            elif msg.message_name == "STATUSTEXT":
                self.inbox.texts.append(str(fields.get("text", "")))

    def wait_vehicle(self) -> None:
        """Wait for system `system_id` with component 191, or raise VehicleAbsent."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            for s in self.sdk.get_systems():
                if s.get_system_id() == self.system_id \
                        and VEHICLE_COMPONENT_ID in s.component_ids():
                    self.system = s
                    self.direct = MavlinkDirect(s)
                    for name in ("HEARTBEAT", "NAMED_VALUE_FLOAT", "STATUSTEXT"):
                        self.direct.subscribe_message(name, self._on_message)
                    return
            time.sleep(0.05)
        raise VehicleAbsent(f"no heartbeat from {self.system_id}/191 on {self.url} "
                            f"within {self.timeout_s:g} s")

    def _texts_since(self, n: int) -> list[str]:
        with self.inbox.lock:
            return list(self.inbox.texts[n:])

    def _text_count(self) -> int:
        with self.inbox.lock:
            return len(self.inbox.texts)

    def command(self, command: int, params: list[float]) -> CommandResult:
        """COMMAND_LONG to 191; the final ACK and, for a refusal, the vehicle's reason."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields: dict[str, float | int] = {"target_system": self.system_id,
                                          "target_component": VEHICLE_COMPONENT_ID,
                                          "command": command, "confirmation": 0}
        fields.update({f"param{i + 1}": v for i, v in enumerate(p)})
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self.system_id, VEHICLE_COMPONENT_ID,
                             json.dumps(fields))
        before = self._text_count()
        try:
            ack = self.direct.send_command(msg)
        except MavlinkDirectError as exc:
            raise NoAnswer(f"no COMMAND_ACK from 191 ({exc.result.name})") from None
        result = CommandResult(int(json.loads(ack.fields_json)["result"]))
        if result.result != 0:
            # Fathom says the reason just before the ACK; other components may say it after
            before_ack = self._texts_since(before)
            if before_ack:
                result.text = before_ack[-1]
            else:
                time.sleep(0.3)
                after = self._texts_since(before)
                result.text = after[0] if after else ""
        return result

    def status(self, listen_s: float) -> tuple[dict[str, Any] | None, dict[str, float],
                                               list[str]]:
        """(heartbeat fields, named values, status texts) heard within `listen_s`."""
        time.sleep(listen_s)
        with self.inbox.lock:
            return self.inbox.heartbeat, dict(self.inbox.values), list(self.inbox.texts)

    def _param(self) -> Any:
        from mavsdk.plugins.param import Param, ParamError, ProtocolVersion

        param = Param(self.system)
        with contextlib.suppress(ParamError):  # always raises UNKNOWN, yet the selection is
            param.select_component(VEHICLE_COMPONENT_ID, ProtocolVersion.V1)  # applied
        return param

    def param_list(self) -> dict[str, float]:
        """Every REAL32 parameter of 191."""
        params = self._param().get_all_params()
        return {p.name: float(p.value) for p in params.float_params}

    def param_get(self, name: str) -> float:
        """One parameter by name; NoAnswer when 191 does not know it."""
        from mavsdk.plugins.param import ParamError

        try:
            return float(self._param().get_param_float(name))
        except ParamError as exc:
            raise NoAnswer(f"{name}: {exc.result.name.lower()}") from None

    def param_set(self, name: str, value: float) -> tuple[bool, str]:
        """Set a parameter: (accepted, the vehicle's STATUSTEXT about it)."""
        from mavsdk.plugins.param import ParamError

        before = self._text_count()
        param = self._param()
        try:
            param.set_param_float(name, value)
            ok = True
        except ParamError:
            ok = False
        time.sleep(0.2)
        new = [t for t in self._texts_since(before) if name in t]
        return ok, (new[-1] if new else "")
