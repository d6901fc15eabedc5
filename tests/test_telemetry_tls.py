"""TLS and user/password authentication of the telemetry session, over real Zenoh sessions.

A throwaway CA and its certificates (subjectAltName IP:127.0.0.1, DNS:localhost: rustls
checks the name connected to) are made at test time with the `openssl` command line. The
vehicle is the real `TelemetryPublisher`, the shore the real `ConsoleSubscriber` (and once
`fathom console --config` itself); both are configured only through `[telemetry]` settings
and Fathom's own mapping (`protocol/zenoh_session.py`), on `tls/127.0.0.1` free ports with
scouting off. What must not connect is judged against what must: each refused end has had
at least as long, plus a few seconds of records, as the accepted end needed.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from runtime_harness import ROOT, wait_for
from test_telemetry import _sample

from config.load import with_overrides
from config.settings import Settings
from protocol.telemetry import TelemetryPublisher
from service.console.model import FleetView
from service.console.subscriber import UNAUTHENTICATED, ConsoleSubscriber, console_config

OPENSSL = shutil.which("openssl")
pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(OPENSSL is None, reason="needs the `openssl` command line (not on PATH) "
                                               "to make a throwaway CA and certificates"),
]

VEHICLE = "medusa"
SHORE_USER = "fathom-shore"
VEHICLE_USER = "medusa"
HEARD_S = 60.0  # generous: the accepted end must hear the vehicle within this
ANY_PORT = ["tls/127.0.0.1:0"]  # the listening end binds a port the OS picks and says which
EXTRA_RECORDS = 15  # then 3 s more of records (5 Hz) during which the refused ends stay deaf

CNF = """\
[req]
distinguished_name = dn
prompt = no
[dn]
CN = fathom throwaway CA
[ca]
basicConstraints = critical,CA:TRUE
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
[leaf]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = serverAuth,clientAuth
subjectAltName = IP:127.0.0.1,DNS:localhost
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
"""


@dataclass(frozen=True)
class Pair:
    """A certificate and its private key (PEM files)."""

    cert: str
    key: str


@dataclass(frozen=True)
class Pki:
    """The throwaway CAs, certificates, password files and the accepted users' dictionary."""

    ca: str  # the CA both ends trust
    other_ca: str  # a CA that signed only the stranger
    vehicle: Pair  # signed by `ca`
    shore: Pair  # signed by `ca`
    stranger: Pair  # signed by `other_ca`
    shore_password: str
    vehicle_password: str
    wrong_password: str
    users: str  # "user:password" lines a listening end accepts


def _openssl(cwd: Path, *args: str) -> None:
    """Run the openssl command line in `cwd`; fail with its stderr."""
    assert OPENSSL is not None
    done = subprocess.run([OPENSSL, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, f"openssl {' '.join(args)}: {done.stderr}"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """A throwaway PKI (P-256 keys: fast to make) and credentials in a tmp dir."""
    d = tmp_path_factory.mktemp("zenoh-pki")
    (d / "openssl.cnf").write_text(CNF)
    for name in ("ca", "other_ca", "vehicle", "shore", "stranger"):
        _openssl(d, "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256",
                 "-out", f"{name}.key")
    for name, cn in (("ca", "fathom throwaway CA"), ("other_ca", "someone else's CA")):
        _openssl(d, "req", "-x509", "-new", "-config", "openssl.cnf", "-extensions", "ca",
                 "-key", f"{name}.key", "-subj", f"/CN={cn}", "-days", "2",
                 "-out", f"{name}.pem")
    for serial, (name, ca) in enumerate(
            (("vehicle", "ca"), ("shore", "ca"), ("stranger", "other_ca")), start=1):
        _openssl(d, "req", "-new", "-config", "openssl.cnf", "-key", f"{name}.key",
                 "-subj", f"/CN={name}", "-out", f"{name}.csr")
        _openssl(d, "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem",
                 "-CAkey", f"{ca}.key", "-set_serial", str(serial), "-days", "2",
                 "-extfile", "openssl.cnf", "-extensions", "leaf", "-out", f"{name}.pem")
    secrets = {"shore.pw": "shore-s3cret", "vehicle.pw": "vehicle-s3cret",
               "wrong.pw": "not-the-password"}
    for file, password in secrets.items():
        (d / file).write_text(password + "\n")
    (d / "users").write_text(f"{SHORE_USER}:shore-s3cret\n{VEHICLE_USER}:vehicle-s3cret\n")

    def pair(name: str) -> Pair:
        return Pair(str(d / f"{name}.pem"), str(d / f"{name}.key"))

    return Pki(ca=str(d / "ca.pem"), other_ca=str(d / "other_ca.pem"), vehicle=pair("vehicle"),
               shore=pair("shore"), stranger=pair("stranger"),
               shore_password=str(d / "shore.pw"), vehicle_password=str(d / "vehicle.pw"),
               wrong_password=str(d / "wrong.pw"), users=str(d / "users"))


def _settings(vehicle: str = VEHICLE, /, **telemetry: object) -> Settings:
    """Defaults with these `[telemetry]` keys; scouting off, no endpoints unless given."""
    keys: dict[str, object] = {"vehicle.name": vehicle, "telemetry.enabled": True,
                               "telemetry.scouting": False, "telemetry.listen": [],
                               "telemetry.connect": []}
    keys.update({f"telemetry.{k}": v for k, v in telemetry.items()})
    return with_overrides(Settings(), keys)


def _secured(pki: Pki, me: Pair, user: str, password_file: str, **more: object) -> Settings:
    """Full TLS and credentials for one end; `more` overrides or adds `[telemetry]` keys."""
    keys: dict[str, object] = {"tls_root_ca": pki.ca, "tls_cert": me.cert, "tls_key": me.key,
                               "user": user, "password_file": password_file,
                               "auth_dictionary_file": pki.users}
    keys.update(more)
    return _settings(**keys)


@contextlib.contextmanager
def _vehicles(*settings: Settings) -> Iterator[list[TelemetryPublisher]]:
    """Real publishers, started, each fed 10 Hz records (decimated to 5 Hz) and an event."""
    pubs = [TelemetryPublisher(s, dict) for s in settings]
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.is_set():
            for pub in pubs:
                pub.offer(_sample(t=k * 0.1))
            k += 1
            stop.wait(0.1)

    for pub in pubs:
        pub.start()
        pub.event(0.0, "engaged", "engaged over TLS", 6)
    feeder = threading.Thread(target=feed, name="tls-test-feed", daemon=True)
    feeder.start()
    try:
        yield pubs
    finally:
        stop.set()
        feeder.join(timeout=10)
        for pub in pubs:
            pub.close(linger_s=0.0)


class Views(list[FleetView]):
    """The consoles' views; `listening()`: the endpoints the first one bound (port 0 told)."""

    listening: Callable[[], list[str]] = list


def _bound(listening: Callable[[], list[str]]) -> list[str]:
    """The TLS endpoint a listening end bound on `ANY_PORT`, once its session is up."""
    eps = wait_for(lambda: [e for e in listening() if e.startswith("tls/")], HEARD_S,
                   what="the listening end's bound port")
    return eps[:1]


@contextlib.contextmanager
def _consoles(*settings: Settings, listen: list[str] | None = None,
              connect: list[str] | None = None) -> Iterator[Views]:
    """Real console subscribers, configured as `fathom console` is; their views."""
    views = Views(FleetView() for _ in settings)
    subs = [ConsoleSubscriber(v, console_config(s.telemetry, None, listen, connect))
            for v, s in zip(views, settings, strict=True)]
    try:
        for sub in subs:
            sub.open()
        views.listening = subs[0].listening
        yield views
    finally:
        for sub in subs:
            sub.close()


def _records(view: FleetView, vehicle: str = VEHICLE) -> int:
    """Telemetry records this view received from `vehicle`."""
    snap = view.snapshot(0.0)["vehicles"]
    assert isinstance(snap, dict)
    return int(snap[vehicle]["records"]) if vehicle in snap else 0


def _heard(view: FleetView, vehicle: str = VEHICLE) -> bool:
    """This view has `vehicle`'s records and its event."""
    snap = view.snapshot(0.0)["vehicles"]
    assert isinstance(snap, dict)
    v = snap.get(vehicle)
    return bool(v and v["records"] > 0 and any(e["code"] == "engaged" for e in v["events"]))


def _hear_then_more(view: FleetView, vehicle: str = VEHICLE) -> None:
    """Wait until `view` hears `vehicle`, then for EXTRA_RECORDS more of its records."""
    wait_for(lambda: _heard(view, vehicle), HEARD_S, what=f"the accepted end to hear {vehicle}")
    n = _records(view, vehicle)
    wait_for(lambda: _records(view, vehicle) >= n + EXTRA_RECORDS, HEARD_S,
             what=f"{EXTRA_RECORDS} more records from {vehicle}")


@pytest.mark.parametrize("listener", ["vehicle", "shore"])
def test_tls_and_password_carry_telemetry_and_events_either_way(pki: Pki, listener: str) -> None:
    """Both ends fully secured: the console hears records and the event, whichever listens."""
    vehicle_listens = listener == "vehicle"
    shore = _secured(pki, pki.shore, SHORE_USER, pki.shore_password)
    if vehicle_listens:
        with _vehicles(_secured(pki, pki.vehicle, VEHICLE_USER, pki.vehicle_password,
                                listen=ANY_PORT)) as pubs, \
                _consoles(shore, connect=_bound(lambda: pubs[0].listening)) as views:
            _carried(pubs[0], views[0])
    else:
        with _consoles(shore, listen=ANY_PORT) as views:
            ep = _bound(views.listening)
            with _vehicles(_secured(pki, pki.vehicle, VEHICLE_USER, pki.vehicle_password,
                                    connect=ep)) as pubs:
                _carried(pubs[0], views[0])


def _carried(pub: TelemetryPublisher, view: FleetView) -> None:
    """Records and the event reached the console; nothing else did."""
    wait_for(lambda: _heard(view), HEARD_S, what="records and the event over TLS")
    wait_for(lambda: pub.connected, HEARD_S, what="the publisher's session")
    assert view.names() == [VEHICLE]
    assert pub.stats.published > 0 and pub.stats.events_published == 1


def test_consoles_with_a_wrong_password_no_credentials_or_the_wrong_ca_hear_nothing(
        pki: Pki) -> None:
    """The vehicle listens; only the console with the CA and the right password hears it."""
    vehicle = _settings(listen=ANY_PORT, tls_root_ca=pki.ca, tls_cert=pki.vehicle.cert,
                        tls_key=pki.vehicle.key, auth_dictionary_file=pki.users)
    right = {"tls_root_ca": pki.ca, "user": SHORE_USER, "password_file": pki.shore_password}
    refused = {
        "wrong password": _settings(**(right | {"password_file": pki.wrong_password})),
        "no credentials": _settings(tls_root_ca=pki.ca),
        "unknown user": _settings(**(right | {"user": "fathom-intruder"})),
        "no CA (system roots)": _settings(**(right | {"tls_root_ca": ""})),
        "another CA": _settings(**(right | {"tls_root_ca": pki.other_ca})),
    }
    with _vehicles(vehicle) as pubs, _consoles(
            _settings(**right), *refused.values(),
            connect=_bound(lambda: pubs[0].listening)) as (good, *bad):
        _hear_then_more(good)
        heard = {why: v.names() for why, v in zip(refused, bad, strict=True) if v.names()}
        assert heard == {}, f"refused consoles heard vehicles: {heard}"


def test_a_listening_console_hears_only_vehicles_with_the_right_password_and_ca(
        pki: Pki) -> None:
    """The shore listens; only the vehicle with the CA and the right password is heard."""
    shore = _settings(tls_root_ca=pki.ca, tls_cert=pki.shore.cert, tls_key=pki.shore.key,
                      auth_dictionary_file=pki.users)
    with _consoles(shore, listen=ANY_PORT) as views:
        ep = _bound(views.listening)
        right = {"connect": ep, "tls_root_ca": pki.ca, "user": VEHICLE_USER,
                 "password_file": pki.vehicle_password}
        refused = {
            "medusa-wrongpw": right | {"password_file": pki.wrong_password},
            "medusa-nocred": {"connect": ep, "tls_root_ca": pki.ca},
            "medusa-otherca": right | {"tls_root_ca": pki.other_ca},
        }
        view = views[0]
        with _vehicles(_settings(**right),
                       *(_settings(name, **keys) for name, keys in refused.items())):
            _hear_then_more(view)
        assert view.names() == [VEHICLE]


def test_mutual_tls_refuses_a_console_without_a_certificate_from_the_ca(pki: Pki) -> None:
    """`tls_mtls` vehicle: only a console presenting (`tls_mtls`) a CA certificate hears it."""
    vehicle = _settings(listen=ANY_PORT, tls_root_ca=pki.ca, tls_cert=pki.vehicle.cert,
                        tls_key=pki.vehicle.key, tls_mtls=True, auth_dictionary_file=pki.users)
    creds = {"tls_root_ca": pki.ca, "user": SHORE_USER, "password_file": pki.shore_password}
    mine = {"tls_cert": pki.shore.cert, "tls_key": pki.shore.key}
    refused = {
        "no certificate": _settings(**creds),
        # zenoh's TLS client presents its certificate only with enable_mtls set on its side
        "certificate, tls_mtls off": _settings(**(creds | mine)),
        "certificate of another CA": _settings(**(creds | {
            "tls_cert": pki.stranger.cert, "tls_key": pki.stranger.key, "tls_mtls": True})),
    }
    with _vehicles(vehicle) as pubs, _consoles(
            _settings(**(creds | mine | {"tls_mtls": True})), *refused.values(),
            connect=_bound(lambda: pubs[0].listening)) as (good, *bad):
        _hear_then_more(good)
        heard = {why: v.names() for why, v in zip(refused, bad, strict=True) if v.names()}
        assert heard == {}, f"refused consoles heard vehicles: {heard}"


def test_fathom_console_with_a_tls_config_file_sees_the_vehicle(pki: Pki,
                                                               tmp_path: Path) -> None:
    """`fathom console --config shore.toml` (docs' CA, user, password) gets records and status."""
    vehicle = _settings(listen=ANY_PORT, tls_root_ca=pki.ca, tls_cert=pki.vehicle.cert,
                        tls_key=pki.vehicle.key, auth_dictionary_file=pki.users)
    shore_toml = tmp_path / "shore.toml"
    shore_toml.write_text("[telemetry]\n" + "".join(
        f"{k} = {json.dumps(v)}\n" for k, v in (
            ("tls_root_ca", pki.ca), ("user", SHORE_USER),
            ("password_file", pki.shore_password))))

    def snapshot(ep: str) -> dict[str, object] | None:
        once = subprocess.run(
            [sys.executable, "-m", "service", "console", "--config", str(shore_toml),
             "--connect", ep, "--once", "--json", "--wait", "3"],
            cwd=ROOT, capture_output=True, timeout=120, check=False)
        assert once.returncode == 0 or b"no vehicle seen" in once.stderr, once.stderr
        v: dict[str, object] | None = json.loads(once.stdout)["vehicles"].get(VEHICLE)
        return v if v and v.get("records") and v.get("status") and v.get("events") else None

    with _vehicles(vehicle) as pubs:
        [ep] = _bound(lambda: pubs[0].listening)
        v = wait_for(lambda: snapshot(ep), 2 * HEARD_S, step=1.0,
                     what="the vehicle in the console's snapshot")
    assert v["state"] == "live" and v["engaged"] is True
    assert [e["code"] for e in v["events"]] == ["engaged"]
    assert v["status"]["health"] == "ok" and v["status"]["vehicle"] == VEHICLE


def _docs_setup(tmp_path: Path, addr: str) -> Path:
    """Run docs/telemetry.md's one-command set-up block in `tmp_path`; the `zenoh/` dir."""
    docs = (ROOT / "docs" / "telemetry.md").read_text()
    block = docs.split("<!-- zenoh-setup -->", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    block = block.replace("VEHICLE_ADDR=192.168.2.2", f"VEHICLE_ADDR={addr}", 1)
    done = subprocess.run(["sh", "-c", block], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    return tmp_path / "zenoh"


def test_the_documented_one_command_set_up_authenticates_and_clears_the_banner(
        tmp_path: Path) -> None:
    """docs/telemetry.md's block, run as written: the vehicle with its fragment (paths moved
    from /etc/fathom/zenoh to where the block wrote them) and `fathom console --config
    shore.toml --once` see each other, and the screen has no unauthenticated banner; the
    same console without the config shows it (and hears nothing: the vehicle wants a
    password)."""
    from config.load import load

    d = _docs_setup(tmp_path, "127.0.0.1")
    vehicle_toml = d / "vehicle.toml"
    vehicle_toml.write_text(vehicle_toml.read_text().replace("/etc/fathom/zenoh", str(d)))
    vehicle = with_overrides(load(str(vehicle_toml)), {
        "vehicle.name": VEHICLE, "telemetry.enabled": True, "telemetry.scouting": False,
        "telemetry.listen": ANY_PORT, "telemetry.connect": []})

    def screen(ep: str, *config: str) -> str:
        once = subprocess.run(
            [sys.executable, "-m", "service", "console", *config, "--connect", ep, "--once",
             "--wait", "3"], cwd=ROOT, capture_output=True, text=True, timeout=120,
            check=False)
        assert once.returncode == 0 or "no vehicle seen" in once.stderr, once.stderr
        return once.stdout

    with _vehicles(vehicle) as pubs:
        [ep] = _bound(lambda: pubs[0].listening)
        text = wait_for(lambda: (s := screen(ep, "--config", str(d / "shore.toml")))
                        and "● live" in s and s, 2 * HEARD_S, step=1.0,
                        what="the vehicle live on the authenticated console's screen")
        assert VEHICLE in text and "unauthenticated" not in text
        bare = screen(ep)
    assert UNAUTHENTICATED in bare and "● live" not in bare
