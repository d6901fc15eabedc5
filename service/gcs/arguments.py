"""The options and actions of `fathom gcs`, without pymavlink: `fathom gcs --help` builds them
without importing the client."""

from __future__ import annotations

import argparse

from protocol.mavlink.defaults import MANOEUVRE_DEFAULTS

DEFAULT_URL = "udpin:127.0.0.1:14550"  # where the service's default gcs_url (udpout) sends
MODE_NUMBERS = {"off": 0, "simple": 1, "precise": 2, "altitude": 3, "formation": 4}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options and sub-commands of `fathom gcs`."""
    parser.add_argument("--url", default=DEFAULT_URL,
                        help=f"MAVLink connection (default {DEFAULT_URL}: listen where the "
                             "service's udpout sends); udpin:H:P, udpout:H:P, tcp:H:P, "
                             "tcpin:H:P or /dev/ttyX:BAUD")
    parser.add_argument("--system-id", type=int, default=1, help="the vehicle's system id")
    parser.add_argument("--signing-key-file", default="",
                        help="MAVLink 2 signing key file (64 hex digits or 32 raw bytes)")
    parser.add_argument("--timeout", type=float, default=5.0,
                        help="seconds to wait for the vehicle's heartbeat (default 5)")
    # kept so scripts that name them still run: there is one client, and no MAVSDK log
    parser.add_argument("--backend", choices=("auto", "pymavlink", "mavsdk"), default="auto",
                        help="auto or pymavlink: the one client (mavsdk: refused; MAVSDK is "
                             "no longer a backend)")
    parser.add_argument("--verbose", action="store_true", help="no effect (there is no MAVSDK "
                        "log any more)")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    st = sub.add_parser("status", help="heartbeat, mode, engaged, live values")
    st.add_argument("--listen", type=float, default=2.0, help="seconds to listen (default 2)")
    w = sub.add_parser("watch", help="stay connected (GCS heartbeat 1 Hz) so the service "
                                     "does not report the ground station lost; print what "
                                     "the vehicle says, until Ctrl-C/SIGTERM")
    w.add_argument("--every", type=float, default=5.0, metavar="S",
                   help="seconds between status lines (default 5)")
    sub.add_parser("engage", help="start the vertical controller")
    sub.add_parser("disengage", help="stop it and release the thrusters")
    d = sub.add_parser("depth", help="depth target (m, positive down)")
    d.add_argument("value", type=float)
    a = sub.add_parser("altitude", help="altitude target (m above the floor)")
    a.add_argument("value", type=float)
    m = sub.add_parser("mode", help="select the controller")
    m.add_argument("mode", choices=tuple(MODE_NUMBERS))
    c = sub.add_parser("command", help="send any COMMAND_LONG to 191 (id and up to 7 params)")
    c.add_argument("id", type=int)
    c.add_argument("params", type=float, nargs="*")
    p = sub.add_parser("param", help="parameters: list | get NAME | set NAME VALUE")
    psub = p.add_subparsers(dest="param_action", metavar="list|get|set", required=True)
    psub.add_parser("list")
    g = psub.add_parser("get")
    g.add_argument("name")
    s = psub.add_parser("set")
    s.add_argument("name")
    s.add_argument("value", type=float)
    pr = sub.add_parser("profile", help="reference profiles: upload FILE | start | pause | "
                                        "resume | show")
    prsub = pr.add_subparsers(dest="profile_action", metavar="upload|start|pause|resume|show",
                              required=True)
    up = prsub.add_parser("upload", help="CSV of time,value[,frame] or a QGC .waypoints file")
    up.add_argument("file")
    up.add_argument("--start", action="store_true", help="start it once uploaded")
    prsub.add_parser("start")
    prsub.add_parser("pause")
    prsub.add_parser("resume")
    prsub.add_parser("show", help="download the profile the vehicle holds")
    ma = sub.add_parser("manoeuvre", help="identification manoeuvre flown onboard: "
                                          "start [options] | stop")
    masub = ma.add_subparsers(dest="manoeuvre_action", metavar="start|stop", required=True)
    mst = masub.add_parser("start", help="fly a PRBS/chirp of thrust in a depth band, "
                                         "engaged, under the envelope; then hold")
    duration, top, bottom, lo, hi, seed = MANOEUVRE_DEFAULTS
    mst.add_argument("--kind", choices=("prbs", "chirp"), default="prbs")
    mst.add_argument("--duration", type=float, default=duration, metavar="S")
    mst.add_argument("--band", type=float, nargs=2, default=(top, bottom),
                     metavar=("TOP_M", "BOTTOM_M"))
    mst.add_argument("--level", type=float, nargs=2, default=(lo, hi),
                     metavar=("MIN_PCT", "MAX_PCT"), help="PRBS step magnitudes (rpm %%)")
    mst.add_argument("--seed", type=int, default=int(seed))
    masub.add_parser("stop", help="end it and hold the current depth")


