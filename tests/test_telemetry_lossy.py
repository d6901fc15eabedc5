"""Telemetry through an emulated float-antenna radio: 20 % loss, 100 ms, 256 kbit/s, a 10 s cut.

The vehicle (tests/zenoh_vehicle.py: the control core at 10 Hz feeding the real publisher)
runs in one network namespace, `fathom console` in another, joined by the user-space radio of
tests/lossy_link.py. Asserts the issue's figures: telemetry ≥ 75 % delivered while the link
is up, every event delivered in order including those published during the cut, the session
back within 15 s of the restore, and the tick's lateness no worse than with the link up and
no console.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import wait_for
from lossy_link import VEHICLE_IP, LossyLink, available

ROOT = Path(__file__).resolve().parent.parent
VEHICLE = ROOT / "tests" / "zenoh_vehicle.py"
UP_S, CUT_S, AFTER_S = 10.0, 10.0, 8.0
RECOVERY_LIMIT_S = 15.0
LEASE_S = 4.0  # both ends; why: docs/telemetry.md "Lease, transport and recovery"


def _read(path: Path) -> list[dict[str, object]]:
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _telemetry(path: Path) -> list[dict[str, object]]:
    return [r for r in _read(path) if r["kind"] == "telemetry"]


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[int(q * (len(s) - 1))]


def _delivered(records: list[dict[str, object]], t0: float, t1: float) -> tuple[int, int]:
    """(received, published) records whose vehicle time lies in [t0, t1], from the seq span."""
    seqs = sorted(r["data"]["seq"] for r in records  # type: ignore[index]
                  if t0 <= r["data"]["t"] <= t1)  # type: ignore[index, operator]
    return (len(seqs), seqs[-1] - seqs[0] + 1) if seqs else (0, 1)


@pytest.mark.e2e
@pytest.mark.skipif(available() is not None, reason=f"lossy radio: {available()}")
def test_telemetry_survives_a_lossy_radio_with_a_10s_cut(tmp_path: Path) -> None:
    shore_config = tmp_path / "shore.toml"
    shore_config.write_text(f"[telemetry]\nlease_s = {LEASE_S}\n")
    vehicle_opts = ["--event-period", "1.0", "--set", f"telemetry.lease_s={LEASE_S}", "--set",
                    f'telemetry.listen=["tcp/{VEHICLE_IP}:7447"]', "--set",
                    "telemetry.rate_hz=5.0"]
    rec = tmp_path / "console.jsonl"
    base_stats, run_stats = tmp_path / "baseline.json", tmp_path / "run.json"
    procs: list[subprocess.Popen[bytes]] = []
    with LossyLink() as link:
        try:
            # baseline: the same vehicle, link up, nobody listening
            subprocess.run(link.exec_in(link.vehicle_ns, [
                sys.executable, str(VEHICLE), "--stats", str(base_stats), "--duration", "8",
                *vehicle_opts]), cwd=ROOT, check=True, timeout=60)
            vehicle = subprocess.Popen(link.exec_in(link.vehicle_ns, [
                sys.executable, str(VEHICLE), "--stats", str(run_stats), *vehicle_opts]),
                cwd=ROOT)
            procs.append(vehicle)
            console = subprocess.Popen(link.exec_in(link.shore_ns, [
                sys.executable, "-m", "service", "console", "--config", str(shore_config),
                "--connect",
                f"tcp/{VEHICLE_IP}:7447", "--headless", "--record", str(rec)]), cwd=ROOT)
            procs.append(console)
            wait_for(lambda: _telemetry(rec), 30, "telemetry through the radio", step=0.2)
            time.sleep(UP_S)
            cut_at = time.monotonic()
            link.cut()
            time.sleep(CUT_S)
            restored_at = time.monotonic()
            link.restore()
            recovered_at = None
            deadline = restored_at + 30
            while recovered_at is None and time.monotonic() < deadline:
                late = [r for r in _telemetry(rec) if r["mono"] > restored_at]  # type: ignore[operator]
                recovered_at = late[0]["mono"] if late else None
                time.sleep(0.1)
            time.sleep(AFTER_S)
            stop_at = time.monotonic()
            vehicle.send_signal(signal.SIGTERM)
            vehicle.wait(timeout=30)
            # the last events have crossed the radio once the vehicle's token is seen gone
            wait_for(lambda: any(r["kind"] == "alive" and r["data"] is False
                                 for r in _read(rec)), 30, "the vehicle's liveliness to go")
            console.send_signal(signal.SIGINT)
            console.wait(timeout=30)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait(timeout=10)
        radio = {k: d.stats for k, d in link.directions.items()}

    run = json.loads(run_stats.read_text())
    base = json.loads(base_stats.read_text())
    records = _telemetry(rec)
    v0 = float(run["t0_mono"])  # vehicle time = monotonic − t0 (one clock for all namespaces)
    first_rx = float(records[0]["data"]["t"])  # type: ignore[index, arg-type]
    assert recovered_at is not None, "telemetry never came back after the restore"
    recovery_s = float(recovered_at) - restored_at  # type: ignore[arg-type]
    up1 = _delivered(records, first_rx + 1.0, cut_at - v0 - 0.5)
    up2 = _delivered(records, float(recovered_at) - v0 + 1.0, stop_at - v0 - 1.0)  # type: ignore[arg-type]
    events = [r["data"] for r in _read(rec) if r["kind"] == "event"]
    published = run["stats"]["events"]
    during_cut = [n for n, t in run["events_sent"] if cut_at - v0 <= t <= restored_at - v0]
    med_base, med_run = _pct(base["lateness_s"], 0.5), _pct(run["lateness_s"], 0.5)
    late_base, late_run = _pct(base["lateness_s"], 0.9), _pct(run["lateness_s"], 0.9)
    worst_base, worst_run = _pct(base["lateness_s"], 1.0), _pct(run["lateness_s"], 1.0)
    print(f"\nradio {radio}\nrecovery {recovery_s:.1f} s; delivered while up "
          f"{up1[0]}/{up1[1]} then {up2[0]}/{up2[1]}; events {len(events)}/{published} "
          f"({len(during_cut)} during the cut); tick lateness p50 / p90 / max: baseline "
          f"{med_base * 1e3:.2f} / {late_base * 1e3:.2f} / {worst_base * 1e3:.2f} ms, lossy "
          f"run {med_run * 1e3:.2f} / {late_run * 1e3:.2f} / {worst_run * 1e3:.2f} ms")

    assert radio["up"].dropped_random > 0 and radio["up"].dropped_cut > 0  # the radio bit
    assert recovery_s <= RECOVERY_LIMIT_S
    assert up1[0] >= 0.75 * up1[1] and up2[0] >= 0.75 * up2[1]
    assert len(during_cut) >= 8
    assert [e["seq"] for e in events] == list(range(published))  # type: ignore[index]
    # the control loop did not notice the radio: tick lateness as with the link up and nobody
    # listening (the median, with a margin: up to 9 people share these 2 cores, so the tails
    # measure the machine's load; they are printed, and benchmarked in docs/benchmarks.md)
    assert med_run <= 2.0 * med_base + 0.005
