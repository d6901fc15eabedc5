"""Cost of the ground-station microservices: parameter list/set, a profile upload, signing."""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from gcs_fakes import FakeControl, Wire

from protocol.mavlink import dialect
from protocol.mavlink.mission import MissionServer
from protocol.mavlink.params import PARAMS, ParamService, write_persisted
from protocol.mavlink.signing import SigningGuard, enable_signing
from service.core.profile import ProfileRunner


def _median_us(samples: list[float]) -> float:
    return statistics.median(samples) * 1e6


def param_costs(repeats: int = 200) -> tuple[float, float, float]:
    """(µs to answer PARAM_REQUEST_LIST, µs of a PARAM_SET on the loop, µs of its write on
    the persister thread)."""
    with tempfile.TemporaryDirectory() as tmp:
        control, wire = FakeControl(), Wire()
        svc = ParamService(wire.vehicle, wire.send, control, Path(tmp) / "params.json")
        req = wire.to_vehicle(wire.gcs.param_request_list_encode(1, 191))
        lists, sets, writes = [], [], []
        for i in range(repeats):
            t0 = time.perf_counter()
            svc.handle(req)
            lists.append(time.perf_counter() - t0)
            msg = wire.to_vehicle(wire.gcs.param_set_encode(1, 191, b"FTH_P_KP",
                                                            0.3 + i * 1e-4, 9))
            t0 = time.perf_counter()
            svc.handle(msg)
            sets.append(time.perf_counter() - t0)
            svc.persister.flush()
            wire.sent.clear()
            if i % 10 == 0:
                t0 = time.perf_counter()
                write_persisted(Path(tmp) / "w.json", svc.persisted)
                writes.append(time.perf_counter() - t0)
    return _median_us(lists), _median_us(sets), _median_us(writes)


def upload_cost(items: int = 100, repeats: int = 20) -> float:
    """µs per item of a whole staged upload (request, check, commit) on the server side."""
    costs = []
    for _ in range(repeats):
        control, wire = FakeControl(), Wire()
        srv = MissionServer(wire.vehicle, wire.send, control, ProfileRunner())
        msgs = [wire.to_vehicle(wire.gcs.mission_item_int_encode(
            1, 191, seq, dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_CMD_NAV_LOITER_TIME, 0, 1,
            1.0, 0, 0, 0, 0, 0, 1.0 + (seq % 10) * 0.5, 0)) for seq in range(items)]
        count = wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, items, 0))
        t0 = time.perf_counter()
        srv.handle(count, 0.0)
        for msg in msgs:
            srv.handle(msg, 0.0)
        costs.append((time.perf_counter() - t0) / items)
        assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED
    return _median_us(costs)


def signing_cost(frames: int = 20000) -> tuple[float, float]:
    """(µs to decode a signed frame with the guard, µs to decode it unsigned without)."""
    key = bytes(range(32))
    sender = Wire().gcs
    enable_signing(sender, key)
    signed = [bytearray(sender.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                        .pack(sender)) for _ in range(frames)]
    plain_sender = Wire().gcs
    plain = bytearray(plain_sender.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                      .pack(plain_sender))
    rx = Wire().parser
    SigningGuard(key).attach(rx)
    t0 = time.perf_counter()
    for f in signed:
        rx.decode(f)
    with_guard = (time.perf_counter() - t0) / frames
    rx2 = Wire().parser
    t0 = time.perf_counter()
    for _ in range(frames):
        rx2.decode(bytearray(plain))
    without = (time.perf_counter() - t0) / frames
    return with_guard * 1e6, without * 1e6


def main() -> str:
    """The ground-station figures as a Markdown section."""
    plist, pset, pwrite = param_costs()
    up = upload_cost()
    signed, plain = signing_cost()
    return "\n".join([
        "## Ground-station microservices", "",
        "| what | median |", "|---|---|",
        f"| PARAM_REQUEST_LIST → {len(PARAMS)} PARAM_VALUE | {plist:.0f} µs |",
        f"| PARAM_SET accepted and applied, on the event loop | {pset:.0f} µs |",
        f"| its persistence (2 fsync'd atomic writes, persister thread) | {pwrite:.0f} µs |",
        f"| profile upload, server side, per item (100 items) | {up:.0f} µs |",
        f"| decode a signed COMMAND_LONG through the signing guard | {signed:.1f} µs |",
        f"| decode the same unsigned, no signing | {plain:.1f} µs |", ""])


if __name__ == "__main__":
    print(main())
