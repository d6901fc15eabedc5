"""`fathom sitl`: the simulated vehicle behind MAVLink, behaving like ArduSub on the wire.

What Fathom uses of ArduSub is reproduced (LIBRARIES.md, INTERFACES §2): HEARTBEAT (type
SUBMARINE, autopilot ARDUPILOTMEGA, MANUAL mode, armed flag), arming by
MAV_CMD_COMPONENT_ARM_DISARM with COMMAND_ACK, the depth/attitude/rangefinder streams at
ArduSub's default rates (STREAM_DEFAULTS_HZ) changed by MAV_CMD_SET_MESSAGE_INTERVAL, pilot
input by RC_CHANNELS_OVERRIDE channel 3 (1500 ± 400 µs, lower descends) or MANUAL_CONTROL z
(500 neutral, lower descends) accepted only from the GCS system id, and the pilot-input
failsafe: the last input is held `input_hold_s`, then neutral; after `failsafe_s` without input
the vehicle disarms with the STATUSTEXT "Lost manual control". The failsafe watches while
pilot input drives the thrusters: from the first input after arming that is not a release,
until a release (RC override 0) hands the channel back — so a vehicle armed with nothing
driving it, or released by Fathom's start and stop, stays armed for the next engage, and a
driver that dies is caught. `failsafe_strict` is ArduSub's own rule (counted from the arming,
any input, a release too: an armed vehicle nothing drives disarms). Those three are ArduSub's
parameters FS_PILOT_INPUT (0 disabled, 1 warn only: neutral, still armed, 2 disarm),
FS_PILOT_TIMEOUT (s) and RC_OVERRIDE_TIME (s, −1 never), readable and settable over
PARAM_REQUEST_READ / PARAM_REQUEST_LIST / PARAM_SET with PARAM_VALUE answers as ArduPilot's.
On request it streams SERVO_OUTPUT_RAW, servo 3 being the vertical thrusters' output: what
identification should read, because it says when a command acted, not when it was sent.
Like ArduPilot's MAVLink routing, a frame addressed to another component or system (a command
to Fathom's 191, its ACK) is passed on whole to every client of its endpoint, and so is
another system's pilot input that names no component (MANUAL_CONTROL; RC_CHANNELS_OVERRIDE
to component 0): ArduPilot forwards those to the components of its system it has heard, so
Fathom hears a second ground station's stick. RC_CHANNELS (2 Hz) reports the channels as
overridden: channel 3 the pilot input that drives the thrusters now (the latest message
wins), neutral when none does.

The world is `sim.world.Plant` with a scenario's sea floor, disturbances and sensors
(`sim.scenarios`), plus injected faults (`sim.faults`). Truth for tests, not sent by ArduSub:
NAMED_VALUE_FLOAT from the autopilot — SIM_Z true depth (m), SIM_W heave velocity (m/s),
SIM_T thrust (N), SIM_U rpm % acting on the thrusters, SIM_H true altitude (m, −1 without a
floor) — at `truth_hz`; and `--truth-file` CSV rows at every physics step.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import math
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import IO, Any

import numpy as np

from config.load import load, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from protocol.mavlink.defaults import STANDARD_SURFACE_HPA
from protocol.mavlink.dialect import mavlink2
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.ftp import reply_payload
from protocol.mavlink.link import open_link
from protocol.mavlink.messages import depth_to_pressure
from protocol.mavlink.sinks import RELEASE_EXT, rpm_from_manual_control, rpm_from_rc_override
from protocol.mavlink.url import parse_url
from sim import scenarios
from sim.faults import FaultedDisturbance, FaultSet, load_scenario_file, parse_spec
from sim.scenarios import Scenario
from sim.world import Altimeter, AttitudeSensor, DepthSensor, Plant, SeaFloor

STEP_S = 0.01                              # physics/scheduler step (100 Hz)
MIN_INTERVAL_US = 10_000                   # the scheduler cannot stream faster than a step
REBOOT_CMD_DOWN_S = 2.0                    # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: time down
THROTTLE_CHANNEL = 3                       # ArduSub: RC3 is throttle (heave)
PWM_NEUTRAL, PWM_SPAN = 1500, 400          # ArduSub RC3: 1100..1900 µs
MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 7: "CIRCLE",
         9: "SURFACE", 16: "POSHOLD", 19: "MANUAL", 20: "MOTOR_DETECT", 21: "SURFTRAK"}
PILOT_MODES = {0, 1, 19}                   # modes where pilot throttle drives the thrusters
MANUAL = mavlink2.SUB_MODE_MANUAL
BASE_MODE = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
             | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)  # 81, as ArduSub reports
VERSION_TEXT = "ArduSub V4.5.7 (fathom-sitl)"

# ArduSub's SRx defaults (Hz): EXTRA1 10 (ATTITUDE), EXTRA2 10 (VFR_HUD), POSITION 3,
# EXTRA3 3 (DISTANCE_SENSOR), RAW_SENS 2 (SCALED_PRESSURE2); heartbeat 1 Hz. SERVO_OUTPUT_RAW
# (ArduSub's RC_CHAN group) is off until asked for: servo 3 carries the vertical thrusters'
# output, the rpm % acting on them, as PWM (neutral − u·span/100), stamped in boot µs.
# RC_CHANNELS at 2 Hz, as ArduSub sends it (the channels after overrides).
STREAM_DEFAULTS_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "ATTITUDE": 10.0, "VFR_HUD": 10.0, "GLOBAL_POSITION_INT": 3.0,
    "DISTANCE_SENSOR": 3.0, "SCALED_PRESSURE2": 2.0, "SERVO_OUTPUT_RAW": 0.0,
    "RC_CHANNELS": 2.0}
STREAM_IDS: dict[int, str] = {getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"): name
                              for name in STREAM_DEFAULTS_HZ}
DEPTH_STREAMS = ("SCALED_PRESSURE2", "VFR_HUD", "GLOBAL_POSITION_INT")
RC_CHANNEL_COUNT = 16                      # RC_CHANNELS.chancount, ArduSub's SITL radio

FS_DISABLED, FS_WARN, FS_DISARM = 0, 1, 2  # ArduSub FS_PILOT_INPUT
FS_TIMEOUT_DEFAULT_S = 3.0                 # ArduSub FS_PILOT_TIMEOUT default
PARAM_TYPES = {"FS_PILOT_INPUT": int(mavlink2.MAV_PARAM_TYPE_INT8),
               "FS_PILOT_TIMEOUT": int(mavlink2.MAV_PARAM_TYPE_REAL32),
               "RC_OVERRIDE_TIME": int(mavlink2.MAV_PARAM_TYPE_REAL32)}

ACCEPTED: int = int(mavlink2.MAV_RESULT_ACCEPTED)
FAILED: int = int(mavlink2.MAV_RESULT_FAILED)
UNSUPPORTED: int = int(mavlink2.MAV_RESULT_UNSUPPORTED)
DENIED: int = int(mavlink2.MAV_RESULT_DENIED)


@dataclass(frozen=True)
class SitlOptions:
    """How the simulated autopilot behaves (the CLI options of `fathom sitl`)."""

    system_id: int = 1
    gcs_sysid: int = 255
    armed: bool = False
    z0: float | None = None
    seed: int = 0
    failsafe_s: float = 3.0        # 0 disables the pilot-input failsafe
    failsafe_strict: bool = False  # ArduSub's rule: from the arming, a release counts too
    input_hold_s: float = 0.5      # last pilot input held this long, then neutral
    joystick_gain: float = 1.0     # MANUAL_CONTROL scaling (ArduSub JS_GAIN; 0.5 halves z)
    surface_hpa: float = STANDARD_SURFACE_HPA
    truth_hz: float = 5.0          # NAMED_VALUE_FLOAT SIM_* rate; 0 disables


def _print_line(line: str) -> None:
    """A log line of the SITL on stdout, flushed (the tests and the operator read it live)."""
    print(line, flush=True)


class SitlAutopilot:
    """The ArduSub-like autopilot and its world, advanced in SITL time; no I/O of its own.

    `handle(msg)` takes a received message, `advance(dt)` steps the world and the streams;
    both queue outgoing messages, collected with `outgoing()`. The runner (`serve`) moves
    them over a `Link` with real-time pacing. Its log lines (armed, rebooting, booted) go to
    `say`, which `fathom sitl` leaves at the default: print to stdout, flushed.
    """

    def __init__(self, settings: Settings, scenario: Scenario, faults: FaultSet,
                 options: SitlOptions, say: Callable[[str], None] | None = None) -> None:
        self.say: Callable[[str], None] = say or _print_line
        self.settings = settings
        self.scenario = scenario
        self.faults = faults
        self.opt = options
        self.mav = new_mavlink(options.system_id, mavlink2.MAV_COMP_ID_AUTOPILOT1)
        self.rng = np.random.default_rng(options.seed)
        model = scenario.plant.model(settings.vehicle.model)
        z0 = scenario.z0 if options.z0 is None else options.z0
        self.plant = Plant(model, settings.vehicle.thrusters, z0=z0,
                           lag_s=scenario.plant.lag_s, delay_s=scenario.plant.delay_s,
                           dead_zone_pct=scenario.plant.dead_zone_pct, floor=scenario.floor,
                           disturbance=None, attitude=scenario.attitude)
        self.plant.disturbance = FaultedDisturbance(scenario.disturbance,
                                                    faults)
        self.depth_sensor = replace(scenario.depth_sensor)
        self.altimeter = replace(scenario.altimeter)
        self.attitude_sensor = replace(scenario.attitude_sensor)
        self.depth: float | None = None          # latest reported readings
        self.slant: float | None = None
        self.roll_pitch: tuple[float, float] | None = None
        self.armed = False
        self.mode = MANUAL
        self.failsafe = False
        # ArduSub's parameters (persist across reboots, like its EEPROM)
        self.params: dict[str, float] = {
            "FS_PILOT_INPUT": float(FS_DISARM if options.failsafe_s > 0.0 else FS_DISABLED),
            "FS_PILOT_TIMEOUT": options.failsafe_s if options.failsafe_s > 0.0
            else FS_TIMEOUT_DEFAULT_S,
            "RC_OVERRIDE_TIME": options.input_hold_s}
        self.up = True                           # False while rebooting
        self.down_until = 0.0
        self.boot_t = 0.0
        self.armed_t = 0.0
        self.last_input_t: float | None = None
        self.driven = False                      # the last pilot input drives (no release)
        self.pilot_u = 0.0                       # last accepted pilot command (rpm %)
        self.u = 0.0                             # rpm % acting on the thrusters now
        self.reboots = 0
        self.inputs_refused = 0
        self._out: list[Any] = []
        self._intervals: dict[str, float] = {}
        self._next: dict[str, float] = {}
        self._next_truth = 0.0
        self._reset_streams()
        if options.armed:
            self._set_armed(True, "armed at start")

    # --- time and state ---------------------------------------------------------------
    @property
    def t(self) -> float:
        """SITL time (s)."""
        return self.plant.t

    def _boot_ms(self) -> int:
        return int((self.t - self.boot_t) * 1000.0) & 0xFFFFFFFF

    def _reset_streams(self) -> None:
        self._intervals = {name: _interval_of(hz) for name, hz in STREAM_DEFAULTS_HZ.items()}
        self._next = {name: self.t for name in self._intervals}

    def _status(self, text: str, severity: int) -> None:
        self._out.append(self.mav.statustext_encode(severity, text.encode()[:50]))

    def _set_armed(self, armed: bool, why: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        if armed:
            self.armed_t = self.t
            self.failsafe = False
            self.pilot_u = 0.0
        self._status("Arming motors" if armed else "Disarming motors",
                     mavlink2.MAV_SEVERITY_INFO)
        self.say(f"fathom sitl: t={self.t:.2f} {'armed' if armed else 'disarmed'} ({why})")

    def outgoing(self) -> list[Any]:
        """Messages queued since the last call (nothing is queued while it is down)."""
        out, self._out = self._out, []
        return out

    # --- receiving ----------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        """React to one received message as ArduSub would."""
        if not self.up or self.faults.link_cut(self.t):
            return
        kind = msg.get_type()
        if kind == "COMMAND_LONG" or kind == "COMMAND_INT":
            self._command(msg)
        elif kind == "RC_CHANNELS_OVERRIDE":
            if self._for_us(msg) and self._from_gcs(msg):
                u = rpm_from_rc_override(msg, THROTTLE_CHANNEL, PWM_NEUTRAL, PWM_SPAN)
                raw = int(getattr(msg, f"chan{THROTTLE_CHANNEL}_raw"))
                self._pilot_input(self.pilot_u if u is None else u,
                                  released=raw in (0, RELEASE_EXT))
        elif kind == "MANUAL_CONTROL":
            if msg.target == self.opt.system_id and self._from_gcs(msg):
                self._pilot_input(rpm_from_manual_control(msg) * self.opt.joystick_gain)
        elif (kind == "SET_MODE" and msg.target_system == self.opt.system_id
              and int(msg.custom_mode) in MODES):
            self.mode = int(msg.custom_mode)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET") and \
                self._for_us(msg):
            self._param(kind, msg)
        elif kind == "FILE_TRANSFER_PROTOCOL" and msg.target_component == \
                mavlink2.MAV_COMP_ID_AUTOPILOT1 and msg.target_system == self.opt.system_id:
            # no files here (ArduSub has @PARAM/param.pck): the NAK sends a ground station
            # to the parameter protocol at once, as Fathom's does
            self._out.append(self.mav.file_transfer_protocol_encode(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply_payload(msg.payload))))

    # --- parameters (ArduPilot's parameter protocol, three of ArduSub's) ------------------
    def _param(self, kind: str, msg: Any) -> None:
        names = list(self.params)
        if kind == "PARAM_REQUEST_LIST":
            for name in names:
                self._param_value(name)
            return
        if kind == "PARAM_REQUEST_READ" and msg.param_index >= 0:
            if msg.param_index < len(names):
                self._param_value(names[msg.param_index])
            return
        name = str(msg.param_id)
        if name not in self.params:
            return  # ArduPilot does not answer an unknown name
        if kind == "PARAM_SET":
            self._param_set(name, float(msg.param_value))
        self._param_value(name)

    def _param_set(self, name: str, value: float) -> None:
        """Take a new value when it is one ArduSub would store (else keep the old one)."""
        if not math.isfinite(value):
            return
        if name == "FS_PILOT_INPUT" and value not in (FS_DISABLED, FS_WARN, FS_DISARM):
            return
        if name == "FS_PILOT_TIMEOUT" and value <= 0.0:
            return
        self.params[name] = value

    def _param_value(self, name: str) -> None:
        names = list(self.params)
        self._out.append(self.mav.param_value_encode(
            name.encode(), self.params[name], PARAM_TYPES[name], len(names), names.index(name)))

    @property
    def input_hold_s(self) -> float:
        """How long the last pilot input is held (RC_OVERRIDE_TIME; −1: for ever)."""
        hold = self.params["RC_OVERRIDE_TIME"]
        return math.inf if hold < 0 else hold

    def _for_us(self, msg: Any) -> bool:
        return bool(msg.target_system in (0, self.opt.system_id)
                    and msg.target_component in (0, mavlink2.MAV_COMP_ID_AUTOPILOT1))

    def routes(self, msg: Any) -> bool:
        """Whether ArduPilot's MAVLink routing would pass this frame on to its other links:
        one addressed to another component or system (e.g. a command to 191), or another
        system's pilot input naming no component, signature intact. Other broadcasts are not
        passed on here."""
        target = getattr(msg, "target_system", None)
        if not self.up or self.faults.link_cut(self.t):
            return False
        if msg.get_type() in ("MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
            return self._routes_pilot_input(msg)
        if not isinstance(target, int):
            return False
        return not (target in (0, self.opt.system_id)
                    and getattr(msg, "target_component", 0) in (0, mavlink2.MAV_COMP_ID_AUTOPILOT1))

    def _routes_pilot_input(self, msg: Any) -> bool:
        """Another system's MANUAL_CONTROL (it has no component field) or RC override to
        component 0, for our system: ArduPilot forwards it to our system's other components
        (Fathom, 191). Our own system's input, or an override to component 1, stays here."""
        manual = msg.get_type() == "MANUAL_CONTROL"
        target = msg.target if manual else msg.target_system
        component = 0 if manual else msg.target_component
        return bool(target in (0, self.opt.system_id) and component == 0
                    and msg.get_srcSystem() != self.opt.system_id)

    def throttle_pwm(self) -> int:
        """Channel 3 as RC_CHANNELS reports it: the pilot input driving it now (held
        `input_hold_s`, until a release), else neutral."""
        last = self.last_input_t
        if last is None or not self.driven or self.t - last > self.input_hold_s:
            return PWM_NEUTRAL
        return round(PWM_NEUTRAL - self.pilot_u * PWM_SPAN / 100.0)

    def _from_gcs(self, msg: Any) -> bool:
        ok = bool(msg.get_srcSystem() == self.opt.gcs_sysid)
        if not ok:
            self.inputs_refused += 1
        return ok

    def _pilot_input(self, u: float, released: bool = False) -> None:
        self.last_input_t = self.t
        self.driven = not released  # a release hands the channel back: nothing to watch
        self.pilot_u = u if math.isfinite(u) else 0.0
        if self.failsafe:
            self.failsafe = False

    def _ack(self, msg: Any, result: int) -> None:
        self._out.append(self.mav.command_ack_encode(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        cmd = int(msg.command)
        p1, p2 = float(msg.param1), float(msg.param2)
        if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 not in (0.0, 1.0):
                self._ack(msg, DENIED)
                return
            self._set_armed(p1 == 1.0, f"command from system {msg.get_srcSystem()}")
            self._ack(msg, ACCEPTED)
        elif cmd == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(msg, self._set_interval(int(p1), p2))
        elif cmd == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = STREAM_IDS.get(int(p1))
            if name is None:
                self._ack(msg, FAILED)
                return
            iv = self._intervals[name]
            self._out.append(self.mav.message_interval_encode(
                int(p1), -1 if iv <= 0 else round(iv * 1e6)))
            self._ack(msg, ACCEPTED)
        elif cmd == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            name = STREAM_IDS.get(int(p1))
            if name is None:
                self._ack(msg, FAILED)
                return
            self._ack(msg, ACCEPTED)
            self._emit(name)
        elif cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            if int(p2) not in MODES:
                self._ack(msg, DENIED)
                return
            self.mode = int(p2)
            self._ack(msg, ACCEPTED)
        elif cmd == mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if p1 != 1.0:
                self._ack(msg, UNSUPPORTED)
                return
            self._ack(msg, ACCEPTED)
            self._go_down(REBOOT_CMD_DOWN_S, "reboot command")
        else:
            self._ack(msg, UNSUPPORTED)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        name = STREAM_IDS.get(msg_id)
        if name is None or not math.isfinite(interval_us):
            return FAILED
        if interval_us == 0:
            self._intervals[name] = _interval_of(STREAM_DEFAULTS_HZ[name])
        elif interval_us < 0:
            self._intervals[name] = 0.0          # disabled
        else:
            self._intervals[name] = max(interval_us, MIN_INTERVAL_US) / 1e6
        self._next[name] = self.t
        return ACCEPTED

    # --- reboot -------------------------------------------------------------------------
    def _go_down(self, seconds: float, why: str, crash: bool = False) -> None:
        """The autopilot stops for `seconds`, then boots with defaults (disarmed); a crash
        loses what was queued, a commanded reboot still sends its ACK."""
        if crash:
            self._out.clear()
        self.up = False
        self.down_until = max(self.down_until, self.t + seconds)
        self.armed = False
        self.last_input_t = None
        self.pilot_u = 0.0
        self.say(f"fathom sitl: t={self.t:.2f} rebooting for {seconds:g} s ({why})")

    def _boot(self) -> None:
        self.up = True
        self.boot_t = self.t
        self.reboots += 1
        self.mode = MANUAL
        self.failsafe = False
        self._reset_streams()
        self._status(VERSION_TEXT, mavlink2.MAV_SEVERITY_INFO)
        self.say(f"fathom sitl: t={self.t:.2f} booted (rates reset to defaults)")

    # --- stepping -----------------------------------------------------------------------
    def _thrust_command(self) -> float:
        """rpm % acting on the thrusters now: pilot input, failsafe, faults."""
        t = self.t
        u = 0.0
        if self.up and self.armed and self.mode in PILOT_MODES:
            last = self.last_input_t
            fresh = last is not None and last >= self.armed_t  # input since the arming
            since = t - (last if fresh and last is not None else self.armed_t)
            if fresh and since <= self.input_hold_s:
                u = self.pilot_u
            action = self.params["FS_PILOT_INPUT"]
            watching = (fresh and self.driven) or self.opt.failsafe_strict
            if action != FS_DISABLED and watching and since > self.params["FS_PILOT_TIMEOUT"]:
                if not self.failsafe:  # ArduSub acts once: text, neutral, disarm if asked
                    self.failsafe = True
                    self._status("Lost manual control", mavlink2.MAV_SEVERITY_CRITICAL)
                    if action == FS_DISARM:
                        self._set_armed(False, "pilot-input failsafe")
                u = 0.0
        stuck = self.faults.stuck_rpm(t)
        return u if stuck is None else stuck

    def advance(self, dt: float) -> None:
        """Step the world dt seconds, sample the sensors, run the failsafe and streams."""
        if dt <= 0.0:
            return
        self.u = self._thrust_command()
        self.plant.step(dt, self.u)
        t = self.t
        reboot = self.faults.new_reboot(t)
        if reboot is not None:
            self._go_down(reboot.end_s - t, "injected fault", crash=True)
        if not self.up and t >= self.down_until and not self.faults.rebooting(t):
            self._boot()
        self._sample_sensors(t)
        if self.up:
            for name, interval in self._intervals.items():
                if interval > 0.0 and t + 1e-9 >= self._next[name]:
                    self._next[name] += interval
                    if self._next[name] <= t:
                        self._next[name] = t + interval
                    self._emit(name)
            if self.opt.truth_hz > 0.0 and t + 1e-9 >= self._next_truth:
                self._next_truth = max(self._next_truth + 1.0 / self.opt.truth_hz, t)
                self._emit_truth()
        if self.faults.link_cut(t):
            self._out.clear()

    def _sample_sensors(self, t: float) -> None:
        f = self.faults
        d = self.depth_sensor.sample(t, self.plant, self.rng)
        if d is not None:
            self.depth = float(f.reading("depth", t, d))  # type: ignore[arg-type]
        a = self.altimeter.sample(t, self.plant, self.rng)
        if a is not None:
            self.slant = float(f.reading("altimeter", t, a))  # type: ignore[arg-type]
        elif self.plant.floor is None:
            self.slant = None
        rp = self.attitude_sensor.sample(t, self.plant, self.rng)
        if rp is not None:
            self.roll_pitch = f.reading("attitude", t, rp)  # type: ignore[assignment]

    # --- messages -----------------------------------------------------------------------
    def _emit(self, name: str) -> None:
        t, f, mav = self.t, self.faults, self.mav
        ms = self._boot_ms()
        if name == "HEARTBEAT":
            base = BASE_MODE | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = (mavlink2.MAV_STATE_CRITICAL if self.failsafe else
                      mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY)
            self._out.append(mav.heartbeat_encode(mavlink2.MAV_TYPE_SUBMARINE,
                                                  mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  base, self.mode, status))
        elif name in DEPTH_STREAMS:
            if self.depth is None or f.silent("depth", t):
                return
            depth = self.depth
            if name == "SCALED_PRESSURE2":
                press = depth_to_pressure(depth, self.opt.surface_hpa,
                                          self.settings.mavlink.water_density,
                                          self.settings.mavlink.gravity)
                self._out.append(mav.scaled_pressure2_encode(ms, press, 0.0, 1500))
            elif name == "VFR_HUD":
                self._out.append(mav.vfr_hud_encode(0.0, 0.0, 0, 0, -depth,
                                                    -self.plant.w))
            else:
                rel = -depth * 1000.0
                rel_mm = int(max(min(rel, 2**31 - 1), -(2**31))) if math.isfinite(rel) else 0
                vz = int(max(min(self.plant.w * 100.0, 32767), -32768))
                self._out.append(mav.global_position_int_encode(ms, 0, 0, rel_mm, rel_mm,
                                                                0, 0, vz, 0))
        elif name == "SERVO_OUTPUT_RAW":
            pwm = round(PWM_NEUTRAL - self.u * PWM_SPAN / 100.0)
            us = int((self.t - self.boot_t) * 1e6) & 0xFFFFFFFF
            self._out.append(mav.servo_output_raw_encode(us, 0, PWM_NEUTRAL, PWM_NEUTRAL,
                                                         pwm, PWM_NEUTRAL, 0, 0, 0, 0))
        elif name == "RC_CHANNELS":
            chans = [PWM_NEUTRAL] * RC_CHANNEL_COUNT + [0, 0]
            chans[THROTTLE_CHANNEL - 1] = self.throttle_pwm()
            self._out.append(mav.rc_channels_encode(ms, RC_CHANNEL_COUNT, *chans, 255))
        elif name == "ATTITUDE":
            if self.roll_pitch is None or f.silent("attitude", t):
                return
            roll, pitch = self.roll_pitch
            self._out.append(mav.attitude_encode(ms, roll, pitch, 0.0, 0.0, 0.0, 0.0))
        elif name == "DISTANCE_SENSOR":
            if self.plant.floor is None or f.silent("altimeter", t):
                return
            alt = self.altimeter
            lo, hi = round(alt.min_range_m * 100.0), round(alt.max_range_m * 100.0)
            slant = self.slant
            valid = slant is not None and math.isfinite(slant) and \
                alt.min_range_m <= slant <= alt.max_range_m
            cm = round(slant * 100.0) if valid and slant is not None else hi + 1
            cm = min(max(cm, 0), 65535)
            self._out.append(mav.distance_sensor_encode(
                ms, lo, hi, cm, mavlink2.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0, signal_quality=0 if valid else 1))

    def _emit_truth(self) -> None:
        p = self.plant
        h = p.altitude()
        ms = self._boot_ms()
        for key, value in (("SIM_Z", p.z), ("SIM_W", p.w), ("SIM_T", p.thrust),
                           ("SIM_U", p.rpm_pct), ("SIM_H", -1.0 if h is None else h)):
            self._out.append(self.mav.named_value_float_encode(ms, key.encode(), value))

    def truth_row(self) -> list[object]:
        """One CSV row of truth (see TRUTH_HEADER)."""
        p = self.plant
        h, f = p.altitude(), p.floor_depth()
        return [f"{p.t:.3f}", f"{p.z:.5f}", f"{p.w:.5f}", f"{p.thrust:.4f}",
                f"{p.rpm_pct:.3f}", "" if h is None else f"{h:.5f}",
                "" if f is None else f"{f:.5f}", int(self.armed), int(self.up)]


TRUTH_HEADER = ["t_s", "depth_m", "velocity_mps", "thrust_n", "rpm_pct", "altitude_m",
                "floor_m", "armed", "autopilot_up"]


# --- the runner ---------------------------------------------------------------------------
async def serve(autopilot: SitlAutopilot, endpoint: str, *, speed: float = 1.0,
                duration_s: float | None = None, truth: IO[str] | None = None,
                stop: asyncio.Event | None = None) -> int:
    """Run the autopilot behind `endpoint` in real time (× speed) until stopped: the world
    advances in fixed `STEP_S` steps paced by the wall clock; a machine too slow for `speed`
    makes SITL time run slower, never coarser."""
    def on_message(msg: Any) -> None:
        autopilot.handle(msg)
        if autopilot.routes(msg):  # the raw frame to every client (its sender too)
            link.mav.file.write(msg.get_msgbuf())

    link = await open_link(endpoint, source_system=autopilot.opt.system_id,
                           source_component=mavlink2.MAV_COMP_ID_AUTOPILOT1,
                           on_message=on_message)
    where = endpoint
    if link.local_address is not None and link.endpoint.kind in ("tcpin", "udpin"):
        where = f"{link.endpoint.kind}:{link.local_address[0]}:{link.local_address[1]}"
    print(f"fathom sitl: ready on {where} (system {autopilot.opt.system_id}, "
          f"scenario {autopilot.scenario.name}, GCS system {autopilot.opt.gcs_sysid})",
          flush=True)
    writer = csv.writer(truth) if truth is not None else None
    if writer is not None:
        writer.writerow(TRUTH_HEADER)
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    next_wake = loop.time()
    try:
        while not stop.is_set():
            next_wake += STEP_S / speed
            delay = next_wake - loop.time()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), delay)
            else:                       # behind: catch up step by step, serving the link
                await asyncio.sleep(0)
                if delay < -1.0:        # far behind (suspended, overloaded): SITL time slips
                    next_wake = loop.time()
            # the world keeps its own clock: fixed steps, whatever the wall clock did, so
            # sensor sampling and command timing in SITL time do not depend on the load
            autopilot.advance(STEP_S)
            for msg in autopilot.outgoing():
                link.send(msg)
            if writer is not None:
                writer.writerow(autopilot.truth_row())
            if duration_s is not None and autopilot.t >= duration_s:
                break
    finally:
        await link.close()
        if truth is not None:
            truth.flush()
    return 0


def _interval_of(hz: float) -> float:
    """A stream rate as a period (s); 0 Hz is off."""
    return 1.0 / hz if hz > 0.0 else 0.0


def _default_world() -> Scenario:
    """The world without --scenario: at the surface over a flat 20 m floor, clean sensors
    sampled as fast as ArduSub reads a Bar30 cell and its attitude (50 Hz), sounder 10 Hz."""
    return Scenario(name="default", description="flat 20 m floor", z0=0.0,
                    floor=SeaFloor(kind="flat", depth=20.0),
                    depth_sensor=DepthSensor(rate_hz=50.0), altimeter=Altimeter(rate_hz=10.0),
                    attitude_sensor=AttitudeSensor(rate_hz=50.0))


def build(args: argparse.Namespace) -> SitlAutopilot:
    """The autopilot the parsed options describe (ConfigError on bad options)."""
    try:
        parse_url(args.endpoint)
    except ValueError as exc:
        raise ConfigError(f"--endpoint: {exc}") from None
    settings = load(args.config)
    faults = [parse_spec(s) for s in args.fault]
    if args.scenario_file:
        scenario, file_faults = load_scenario_file(args.scenario_file)
        faults = file_faults + faults
    elif args.scenario:
        scenario = scenarios.get(args.scenario)
    else:
        scenario = _default_world()
    if scenario.settings:
        settings = with_overrides(settings, dict(scenario.settings))
    if args.sensor_rate is not None:
        if not (math.isfinite(args.sensor_rate) and 0.1 <= args.sensor_rate <= 100.0):
            raise ConfigError(f"--sensor-rate: got {args.sensor_rate!r}; expected 0.1..100 Hz")
        scenario = replace(scenario,
                           depth_sensor=replace(scenario.depth_sensor, rate_hz=args.sensor_rate),
                           attitude_sensor=replace(scenario.attitude_sensor,
                                                   rate_hz=args.sensor_rate))
    for name, value, ok in (("--speed", args.speed, args.speed > 0),
                            ("--failsafe-timeout", args.failsafe_timeout,
                             args.failsafe_timeout >= 0),
                            ("--input-hold", args.input_hold, args.input_hold >= 0),
                            ("--joystick-gain", args.joystick_gain, 0 < args.joystick_gain <= 1),
                            ("--truth-hz", args.truth_hz, 0 <= args.truth_hz <= 100),
                            ("--gcs-sysid", args.gcs_sysid, 1 <= args.gcs_sysid <= 255)):
        if not ok or not math.isfinite(value):
            raise ConfigError(f"{name}: got {value!r}; out of range")
    if args.depth is not None and not (math.isfinite(args.depth) and args.depth >= 0):
        raise ConfigError(f"--depth: got {args.depth!r}; expected a depth ≥ 0 m")
    sysid = settings.mavlink.system_id if args.sysid is None else args.sysid
    if not 1 <= sysid <= 255:
        raise ConfigError(f"--sysid: got {sysid}; expected 1..255")
    options = SitlOptions(system_id=sysid, gcs_sysid=args.gcs_sysid, armed=args.arm,
                          z0=args.depth, seed=args.seed, failsafe_s=args.failsafe_timeout,
                          failsafe_strict=args.failsafe_strict,
                          input_hold_s=args.input_hold, joystick_gain=args.joystick_gain,
                          surface_hpa=args.surface_hpa, truth_hz=args.truth_hz)
    return SitlAutopilot(settings, scenario, FaultSet(faults), options)


def run(args: argparse.Namespace) -> int:
    """`fathom sitl`: serve until SIGINT/SIGTERM (or --duration)."""
    autopilot = build(args)
    for line in autopilot.faults.describe():
        print(f"fathom sitl: fault {line}", flush=True)

    async def main() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError):
                loop.add_signal_handler(sig, stop.set)
        with contextlib.ExitStack() as files:
            truth = files.enter_context(open(args.truth_file, "w", newline="", buffering=1)) \
                if args.truth_file else None
            return await serve(autopilot, args.endpoint, speed=args.speed,
                               duration_s=args.duration, truth=truth, stop=stop)

    try:
        return asyncio.run(main())
    except OSError as exc:
        sys.stderr.write(f"fathom sitl: cannot open {args.endpoint}: {exc.strerror or exc}\n")
        return 1
