"""The typed settings tree of one Fathom vehicle: one dataclass per TOML table.

Each field declares its range and doc (see `config.schema`); `docs/configuration.md` is
generated from these declarations (`python -m config.docs`), so code and docs cannot drift.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from config.schema import ConfigError, choice, flag, integer, num, section, strings, text
from config.types import MAX_ALTITUDE_M, Frame
from config.vehicle import HeaveModel, ThrusterCurve

CONTROLLERS = ("simple", "precise", "altitude")


@dataclass(frozen=True)
class VehicleSettings:
    """Which vehicle this is and its believed physics."""

    name: str = text("medusa", "vehicle id: the Zenoh key segment fathom/<name>/…")
    model: HeaveModel = section(HeaveModel, "heave model, SPEC §2 (thesis eq. 3)")
    thrusters: ThrusterCurve = section(ThrusterCurve, "thruster curve, SPEC §3 (thesis eq. 5)")


@dataclass(frozen=True)
class ObserverSettings:
    """Kalman filter of SPEC §5: noise, gating and health limits."""

    fusion: bool = flag(True, "fuse depth cell and echo sounder with a sea-floor depth state "
                              "(false: the thesis's 3-state filters)")
    drag_input: bool = flag(True, "feed the quadratic drag β ż|ż| into the prediction "
                                  "(the precise-following variant)")
    depth_noise_m: float = num(0.03, 1e-4, 10.0, "depth cell noise (1σ)", "m")
    depth_latency_s: float = num(0.0, 0.0, 1.0, "how much older than its arrival a depth "
                                 "sample is (the autopilot's filter, the link): it is fused "
                                 "as of then, the model run back over the lag", "s")
    altitude_noise_m: float = num(0.10, 1e-3, 10.0, "echo sounder noise (1σ)", "m")
    process_accel: float = num(0.02, 1e-6, 100.0,
                               "unmodelled heave acceleration spectral density", "m²/s³")
    process_delta: float = num(1e-3, 1e-9, 10.0, "random-walk density of the bias δ", "m²/s⁵")
    process_floor: float = num(0.01, 1e-6, 100.0, "random-walk density of the floor depth",
                               "m²/s")
    process_floor_rate: float = num(0.01, 1e-8, 100.0, "random-walk density of the floor's "
                                    "rate under the moving vehicle (slopes)", "m²/s³")
    gate_sigma: float = num(4.0, 1.0, 100.0,
                            "innovations beyond this many σ are rejected as outliers")
    max_rejects: int = integer(10, 1, 1000,
                               "consecutive rejected depth samples before the filter resets "
                               "on the measurement and says it lost confidence")
    max_coast_s: float = num(1.5, 0.1, 60.0,
                             "predict-only time without an accepted depth sample before "
                             "the filter is unhealthy", "s")
    max_position_std_m: float = num(0.5, 0.01, 100.0,
                                    "depth standard deviation above which the filter is "
                                    "unhealthy", "m")
    max_altitude_coast_s: float = num(3.0, 0.1, 60.0,
                                      "time without an accepted altimeter sample before the "
                                      "altitude estimate is unhealthy", "s")
    floor_confirm_s: float = num(1.5, 0.0, 30.0,
                                 "a sea floor the altimeter puts deeper than the estimate is "
                                 "believed only after its readings agreed this long (a "
                                 "closer floor after max_rejects readings)", "s")
    floor_max_rate_mps: float = num(0.5, 0.01, 10.0,
                                    "fastest the believed floor may move deeper once a jump "
                                    "is confirmed (the steepest slope × along-track speed)",
                                    "m/s")
    altimeter_max_m: float = num(50.0, 0.5, 1000.0,
                                 "the echo sounder's range: readings within 2 % of it, or of "
                                 "the sensor's own max_distance, are no return", "m")


@dataclass(frozen=True)
class ReferenceSettings:
    """Reference generator of SPEC §6."""

    max_speed_mps: float = num(0.4, 0.01, 5.0, "largest reference vertical speed |ṙ|", "m/s")
    max_accel_mps2: float = num(0.08, 0.001, 5.0, "largest reference acceleration |r̈|",
                                "m/s²")
    smoothing_s: float = num(1.0, 0.0, 30.0, "time constant of the smoother after the "
                                             "time-optimal profile (continuous r̈); 0: none",
                             "s")
    profile_tolerance_m: float = num(0.1, 0.005, 10.0, "a reference-profile item is reached "
                                     "when the estimate is this close to its value (and the "
                                     "reference has arrived)", "m")
    speed_fraction: float = num(0.0, 0.0, 1.0, "> 0: the top speed is this fraction of the "
                                "vehicle's terminal speed in each direction (config/"
                                "capability.py, asymmetric up/down) instead of "
                                "max_speed_mps; 0: max_speed_mps both ways")
    accel_fraction: float = num(0.0, 0.0, 1.0, "> 0: speeding up, the acceleration is this "
                                "fraction of what full thrust gives less the drag at the "
                                "reference's speed; braking, this fraction of full thrust "
                                "the other way at rest (asymmetric, never saturating the "
                                "feed-forward) instead of max_accel_mps2; 0: max_accel_mps2")


@dataclass(frozen=True)
class LqrWeights:
    """Bryson normalisation for the LQR design of one controller (SPEC §7)."""

    max_integral: float = num(12.5, 1e-6, 1e6, "maximum acceptable integral error", "m·s")
    max_position: float = num(2.5, 1e-6, 1e6, "maximum acceptable position error", "m")
    max_velocity: float = num(0.5, 1e-6, 1e6, "maximum acceptable velocity error", "m/s")
    max_command: float = num(1.0, 1e-9, 1e6, "maximum acceptable command (thrust N for "
                                             "simple, acceleration m/s² for precise)")
    weight_integral: float = num(10.0, 0.0, 1e6, "weight wi of the integral state")
    weight_position: float = num(4.0, 0.0, 1e6, "weight wp of the position state")
    weight_velocity: float = num(0.6, 0.0, 1e6, "weight wd of the velocity state")


def _lqr_precise() -> LqrWeights:
    return LqrWeights(max_integral=2.5, max_position=1.0, max_velocity=0.5, max_command=1.0,
                      weight_integral=0.08, weight_position=0.3, weight_velocity=20.0)


@dataclass(frozen=True)
class SimpleGains:
    """Controller A: PID on the linearised model, T = −(kp e + ki ∫e + kd ż)."""

    kp: float = num(17.1174, 0.0, 1e5, "proportional gain", "N/m")
    ki: float = num(3.3645, 0.0, 1e5, "integral gain", "N/(m·s)")
    kd: float = num(48.2326, 0.0, 1e5, "derivative gain (on the measured velocity)", "N·s/m")
    antiwindup: float = num(0.5, 0.0, 100.0, "back-calculation gain 1/Tt", "1/s")
    use_delta_estimate: bool = flag(False, "add the observer's buoyancy estimate as "
                                           "feed-forward thrust −δ̂/γ")
    lqr: LqrWeights = section(LqrWeights, "LQR weights these gains came from")


@dataclass(frozen=True)
class PreciseGains:
    """Controllers B and C: feedback linearisation, gains on the error dynamics."""

    kp: float = num(0.3015, 0.0, 1e3, "proportional gain", "1/s²")
    ki: float = num(0.0327, 0.0, 1e3, "integral gain", "1/s³")
    kd: float = num(1.2387, 0.0, 1e3, "derivative gain", "1/s")
    antiwindup: float = num(0.5, 0.0, 100.0, "back-calculation gain 1/Tt", "1/s")
    use_delta_estimate: bool = flag(True, "cancel the observer's buoyancy estimate δ̂ "
                                          "(the thesis leaves it to the integral)")
    integral_leak: float = num(0.1, 0.0, 10.0, "while δ̂ is used, the integral decays at this "
                                               "rate so it does not absorb what δ̂ already "
                                               "cancels (0: a pure integral)", "1/s")
    lqr: LqrWeights = section(LqrWeights, "LQR weights these gains came from")


def _precise() -> PreciseGains:
    return PreciseGains(lqr=_lqr_precise())


@dataclass(frozen=True)
class ControllerSettings:
    """The three controllers of SPEC §7 and which one runs by default."""

    default: str = choice("precise", CONTROLLERS, "controller selected at start")
    bumpless_s: float = num(2.0, 0.0, 60.0, "time constant over which the thrust applied at "
                                            "engage or mode switch hands over to the law", "s")
    simple: SimpleGains = section(SimpleGains, "controller A, simple depth")
    precise: PreciseGains = section(_precise, "controller B, precise-following depth")
    altitude: PreciseGains = section(_precise, "controller C, precise-following altitude")


@dataclass(frozen=True)
class SafetySettings:
    """The safety envelope, timeouts and failsafe reactions."""

    max_depth_m: float = num(20.0, 0.1, 6000.0, "deepest allowed depth: references are "
                                                "clamped, a breach surfaces the vehicle", "m")
    surface_margin_m: float = num(1.0, 0.0, 100.0, "after a depth breach, climb until this "
                                                   "much shallower than max_depth_m", "m")
    min_altitude_m: float = num(1.0, 0.0, 1000.0, "closest allowed height above the floor",
                                "m")
    altitude_hysteresis_m: float = num(0.5, 0.0, 100.0, "bottom-clearance hold releases only "
                                                        "this far above min_altitude_m", "m")
    max_vertical_speed_mps: float = num(1.0, 0.05, 10.0, "estimated |ż| above this is braked "
                                                         "back to it (the thrust is bounded "
                                                         "and a WARNING said; no failsafe)",
                                        "m/s")
    depth_timeout_s: float = num(1.0, 0.05, 60.0, "depth older than this is stale", "s")
    depth_frozen_s: float = num(10.0, 0.5, 3600.0, "identical depth readings for this long "
                                                   "while thrust acts mean a frozen sensor",
                                "s")
    frozen_travel_m: float = num(0.3, 0.05, 100.0, "identical depth readings while the heave "
                                 "model, driven by the thrust acting and δ̂, moved the vehicle "
                                 "this far mean a frozen sensor (found in about a second under "
                                 "full thrust, not depth_frozen_s)", "m")
    altitude_timeout_s: float = num(3.0, 0.1, 60.0, "altimeter older than this is lost", "s")
    autopilot_timeout_s: float = num(3.0, 1.5, 60.0, "autopilot heartbeat older than this "
                                                     "is lost (heartbeats come at 1 Hz: one "
                                                     "period and half of one for jitter at "
                                                     "least)", "s")
    gcs_timeout_s: float = num(30.0, 1.5, 3600.0, "GCS heartbeat (type GCS, from "
                                                  "mavlink.gcs_system_id) older than this, once "
                                                  "one was heard: the ground station is lost; "
                                                  "no other message counts (heartbeats come at "
                                                  "1 Hz)", "s")
    gcs_lost_action: str = choice("continue", ("continue", "hold", "surface"),
                                  "what to do when the ground station is lost")
    overrun_limit: int = integer(10, 1, 1000, "tick periods missed by consecutive late ticks "
                                              "that fail safe (10 at 10 Hz: a 1 s stall, as "
                                              "long as the depth timeout)")
    surface_speed_mps: float = num(0.3, 0.05, 5.0, "ascent speed of a max-depth surfacing "
                                                   "(never above max_vertical_speed_mps)",
                                   "m/s")


@dataclass(frozen=True)
class MavlinkSettings:
    """The two MAVLink links, the vehicle identity and the thruster sink."""

    autopilot_url: str = text("tcp:127.0.0.1:5760",
                              "autopilot link: udpin:H:P, udpout:H:P, tcp:H:P, tcpin:H:P or "
                              "/dev/ttyX:BAUD")
    gcs_url: str = text("udpout:127.0.0.1:14550", "ground-station link (same forms)")
    system_id: int = integer(1, 1, 255, "the vehicle's MAVLink system id")
    component_id: int = integer(191, 1, 255, "Fathom's component id (ONBOARD_COMPUTER)")
    autopilot_component_id: int = integer(1, 1, 255, "the autopilot's component id")
    gcs_system_id: int = integer(0, 0, 255, "the ground station's system id: only its "
                                            "HEARTBEAT (type GCS; signed when signing is "
                                            "on) counts as the ground station heard; 0: "
                                            "any GCS-type heartbeat")
    sink: str = choice("rc_override", ("rc_override", "manual_control"),
                       "how thruster commands reach the autopilot")
    sink_system_id: int = integer(255, 1, 255, "source system id of sink messages (the "
                                               "autopilot's GCS id, SYSID_MYGCS)")
    throttle_channel: int = integer(3, 1, 18, "RC channel of vertical thrust (rc_override)")
    pwm_neutral: int = integer(1500, 1000, 2000, "neutral PWM (rc_override)", "µs")
    pwm_span: int = integer(400, 1, 500, "PWM change at 100 % command; lower PWM descends",
                            "µs")
    depth_source: str = choice("pressure", ("pressure", "vfr_hud", "global_position"),
                               "where depth comes from")
    water_density: float = num(1025.0, 990.0, 1050.0, "water density for pressure → depth",
                               "kg/m³")
    gravity: float = num(9.80665, 9.7, 9.9, "local gravity", "m/s²")
    sensor_rate_hz: float = num(10.0, 0.5, 100.0, "rate asked of the autopilot's depth, "
                                                  "attitude and rangefinder messages", "Hz")
    tick_hz: float = num(10.0, 1.0, 100.0, "control tick rate", "Hz")
    tick_on_depth: bool = flag(False, "run each tick as soon as a depth sample arrives (at "
                                      "most tick_hz; the fixed-rate slot stays the fallback): "
                                      "sensor-to-thruster latency becomes the processing time "
                                      "instead of up to one tick period")
    telemetry_hz: float = num(2.0, 0.1, 50.0, "NAMED_VALUE_FLOAT rate to the ground station",
                              "Hz")
    signing_key_file: str = text("", "file holding the 32-byte signing key (hex or raw) for "
                                     "the ground-station link; empty: no signing")
    param_file: str = text("", "where accepted parameter sets persist; empty: "
                               "<state_dir>/params.json")
    setpoint_timeout_s: float = num(1.0, 0.1, 60.0, "a SET_POSITION_TARGET_LOCAL_NED stream "
                                    "silent this long is stale: the last value is held",
                                    "s")


@dataclass(frozen=True)
class TelemetrySettings:
    """Zenoh telemetry to the shore console (INTERFACES §3)."""

    enabled: bool = flag(True, "publish over Zenoh")
    mode: str = choice("peer", ("peer", "client", "router"), "zenoh session mode")
    listen: tuple[str, ...] = strings((), "zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447")
    connect: tuple[str, ...] = strings((), "zenoh endpoints to connect to")
    scouting: bool = flag(False, "multicast scouting (off on radio links)")
    rate_hz: float = num(5.0, 0.1, 100.0, "telemetry record rate (decimated from the tick)",
                         "Hz")
    identification_hz: float = num(1.0, 0.01, 10.0, "rate of the online identifier's "
                                   "estimates on `fathom/<vehicle>/identification` (sent "
                                   "only with [identification].enabled)", "Hz")
    lease_s: float = num(4.0, 1.0, 3600.0, "zenoh transport lease: shorter than the radio's "
                                          "cuts (docs/telemetry.md)", "s")
    history: int = integer(1000, 1, 100000, "events kept for late joiners and recovery")
    queue: int = integer(256, 1, 100000, "records queued off the tick before the oldest drop")
    tls_root_ca: str = text("", "TLS root CA file (tls/ endpoints)")
    tls_cert: str = text("", "TLS certificate file")
    tls_key: str = text("", "TLS private key file")
    user: str = text("", "zenoh user name (user/password authentication)")
    password_file: str = text("", "file holding the zenoh password")
    tls_mtls: bool = flag(False, "mutual TLS, set on both ends: a listener requires a client "
                                 "certificate from the CA, a connector presents tls_cert")
    auth_dictionary_file: str = text("", "file of user:password lines accepted from peers "
                                         "(the listening side of user/password auth)")
    heartbeat_s: float = num(1.0, 0.1, 60.0, "events publisher heartbeat: how soon a "
                                             "subscriber notices missed events and recovers "
                                             "them", "s")
    retry_max_s: float = num(2.0, 0.1, 60.0, "longest wait between reconnection attempts "
                                             "after a link cut", "s")


@dataclass(frozen=True)
class RecorderSettings:
    """Flight recorder: the tlog and the per-tick controller log."""

    enabled: bool = flag(True, "record every MAVLink message and every tick")
    directory: str = text("", "where recordings go; empty: <state_dir>/recordings")
    max_bytes: int = integer(50_000_000, 100_000, 10_000_000_000,
                             "rotate a file once it reaches this size", "bytes")
    keep_files: int = integer(20, 1, 10000, "rotated files kept per kind")


@dataclass(frozen=True)
class ServiceSettings:
    """Process-level settings of `fathom run`."""

    state_dir: str = text("", "persisted state (surface pressure, parameters, the uploaded "
                              "profile; one service at a time: a lock refuses a second); "
                              "empty: $STATE_DIRECTORY, else "
                              "~/.local/state/fathom/<vehicle.name>-<mavlink.system_id>")
    log_level: str = choice("info", ("debug", "info", "warning", "error"), "journal log level")


@dataclass(frozen=True)
class IdentificationSettings:
    """Online identification (SPEC §4, beyond the thesis): RLS with forgetting, drift alarms."""

    enabled: bool = flag(False, "run recursive least squares on the tick's data and publish "
                                "estimates (off: no cost, no events)")
    forgetting: float = num(0.998, 0.9, 1.0, "RLS forgetting factor λ per update; memory "
                                             "≈ 1/((1−λ)·update_hz) seconds")
    update_hz: float = num(5.0, 0.5, 50.0, "rate of regression rows (the differentiation "
                                           "grid)", "Hz")
    window_s: float = num(2.2, 0.4, 30.0, "Savitzky–Golay window of the depth "
                                          "differentiator (online and `fathom identify`)", "s")
    polyorder: int = integer(2, 2, 5, "Savitzky–Golay polynomial order")
    min_depth_m: float = num(0.3, 0.0, 100.0, "rows whose window reaches shallower than this "
                                              "are skipped (the surface is not in the model)",
                             "m")
    method: str = choice("output-error", ("output-error", "least-squares"),
                         "`fathom identify`: refine SPEC §4's least squares on the simulated "
                         "depth (output-error), or stop at the least squares")
    shoot_s: float = num(20.0, 2.0, 600.0, "`fathom identify` output-error: each shooting "
                                           "window is simulated from its own start state", "s")
    warmup_s: float = num(60.0, 0.0, 3600.0, "no drift verdict before this much data", "s")
    drift_relative: float = num(0.3, 0.01, 10.0, "α, β or γ further than this fraction from "
                                                 "the configured model is drift")
    drift_delta: float = num(0.02, 0.001, 10.0, "δ further than this from the configured "
                                                "model is drift", "m/s²")
    drift_hold_s: float = num(10.0, 0.0, 3600.0, "a drift must persist this long before the "
                                                 "event", "s")
    drift_clear: float = num(0.5, 0.0, 1.0, "hysteresis: a drift clears once below this "
                                            "fraction of its threshold")
    adapt_controller: bool = flag(False, "hand the confident estimates to the controllers "
                                         "(within the bounds below, with an event)")
    adapt_relative: float = num(0.3, 0.0, 1.0, "adapted α, β, γ stay within this fraction of "
                                               "the configured model")
    adapt_delta: float = num(0.05, 0.0, 10.0, "adapted δ stays within this of the configured "
                                              "model", "m/s²")
    adapt_period_s: float = num(30.0, 1.0, 3600.0, "at most one adaptation per this period",
                                "s")


@dataclass(frozen=True)
class FormationSettings:
    """Vertical formation (issue #17, docs/formation.md): follow a leader's predicted vertical
    state plus an offset, the leader named by its Zenoh vehicle name."""

    enabled: bool = flag(False, "publish this vehicle's formation state on "
                                "`fathom/<vehicle>/formation` and listen to the fleet's")
    fleet: tuple[str, ...] = strings((), "the formation's vehicles by Zenoh name, in order; "
                                         "`leader` (FTH_FORM_LEAD) numbers them from 1")
    leader: int = integer(0, 0, 64, "this vehicle's leader: its position in `fleet` (1 = "
                                    "the first); 0: no leader (formation mode is refused)")
    frame: str = choice("depth", ("depth", "altitude"),
                        "depth: own depth = leader depth + offset; altitude: own altitude = "
                        "leader altitude + offset, each over its own floor")
    offset_m: float = num(0.0, -1000.0, 1000.0, "the offset from the leader in `frame` (depth "
                                                "positive down, altitude positive up)", "m")
    prediction: bool = flag(True, "predict the leader's state at our time from its published "
                                  "plan (false: follow its last estimate, delayed)")
    max_age_s: float = num(5.0, 0.1, 60.0, "a leader state older than this (delay + our "
                                           "time since it came) is stale: hold", "s")
    max_skew_s: float = num(0.5, 0.0, 60.0, "a leader state stamped further ahead of our "
                                            "clock than this is clock skew: hold", "s")
    publish_hz: float = num(1.0, 0.1, 50.0, "rate of this vehicle's formation state", "Hz")
    catch_up_smoothing_s: float = num(0.3, 0.0, 30.0, "time constant of the smoother on "
                                      "the catch-up of the error from the leader's predicted "
                                      "trajectory (the reference's own smoother is "
                                      "[reference].smoothing_s)", "s")

    @property
    def regulated(self) -> Frame:
        """The frame formation mode regulates (`frame`, typed)."""
        return "altitude" if self.frame == "altitude" else "depth"

    @property
    def leader_name(self) -> str | None:
        """The leader's vehicle name, None without one (or an index past the fleet)."""
        if 1 <= self.leader <= len(self.fleet):
            return self.fleet[self.leader - 1]
        return None


@dataclass(frozen=True)
class Settings:
    """A whole vehicle configuration (one TOML file)."""

    vehicle: VehicleSettings = section(VehicleSettings, "the vehicle and its physics")
    observer: ObserverSettings = section(ObserverSettings, "the Kalman filter")
    reference: ReferenceSettings = section(ReferenceSettings, "the reference generator")
    controllers: ControllerSettings = section(ControllerSettings, "the three controllers")
    safety: SafetySettings = section(SafetySettings, "the safety envelope and failsafes")
    mavlink: MavlinkSettings = section(MavlinkSettings, "MAVLink links and thruster sink")
    telemetry: TelemetrySettings = section(TelemetrySettings, "Zenoh telemetry")
    recorder: RecorderSettings = section(RecorderSettings, "the flight recorder")
    service: ServiceSettings = section(ServiceSettings, "the onboard process")
    identification: IdentificationSettings = section(
        IdentificationSettings, "online identification (RLS) and drift alarms")
    formation: FormationSettings = section(FormationSettings, "vertical formation (issue #17)")

    def gains(self, controller: str) -> SimpleGains | PreciseGains:
        """The gains table of a controller by name."""
        if controller not in CONTROLLERS:
            raise ValueError(f"controller: got {controller!r}; expected one of {CONTROLLERS}")
        gains: SimpleGains | PreciseGains = getattr(self.controllers, controller)
        return gains


# -- rules across fields ---------------------------------------------------------------------
# Each field's range is checked alone (config.schema); these are the pairs that are each in
# range but cannot work together. `conflicts` is the one place they live: file load, --set,
# PARAM_SET, persisted parameters and SIGHUP reload all go through `config.load`, which calls it.
SURFACING_MIN_DEPTH_M = 0.5  # a max-depth climb must end this deep at least: at the surface the
#                              estimate hovers around 0 m, so a climb to ≤ 0 m never ends
# MAX_ALTITUDE_M (config.types): no echo sounder ranges further (the governor refuses targets
#                 beyond it), so no altitude can release a hold that keeps more
SAMPLES_PER_TIMEOUT = 2  # a staleness limit spans at least this many sample (or tick) periods
FROZEN_MIN_SAMPLES = 5  # identical readings over fewer samples than this are no evidence


@dataclass(frozen=True)
class Conflict:
    """Fields valid one by one that are fatal together: which, their values, what is allowed.

    `allowed` says, for each key, what it may be given the others' current values, so a
    refusal of one changed key (a PARAM_SET) can name its own limit.
    """

    keys: tuple[str, ...]
    values: tuple[float, ...]
    rule: str  # the requirement in words
    allowed: tuple[tuple[str, str], ...]  # (key, "≤ 19.5 m") for each key

    def allowed_for(self, key: str) -> str:
        """What `key` may be, given the other fields' values ("" when not one of ours)."""
        return dict(self.allowed).get(key, "")

    def __str__(self) -> str:
        given = " and ".join(f"{k} = {v:g}" for k, v in zip(self.keys, self.values, strict=True))
        limits = "; ".join(f"{k} {a}" for k, a in self.allowed)
        return f"{given}: {self.rule} (allowed: {limits})"


def _get(settings: Settings, key: str) -> float:
    node: object = settings
    for part in key.split("."):
        node = getattr(node, part)
    assert isinstance(node, int | float)
    return float(node)


def _at_most(settings: Settings, low: str, high: str, why: str, gap: float = 0.0
             ) -> Conflict | None:
    """`low` + `gap` ≤ `high`."""
    a, b = _get(settings, low), _get(settings, high)
    if a + gap <= b:
        return None
    return Conflict((low, high), (a, b), why, ((low, f"≤ {b - gap:g}"), (high, f"≥ {a + gap:g}")))


def _sum_at_most(settings: Settings, k1: str, k2: str, limit: float, why: str
                 ) -> Conflict | None:
    a, b = _get(settings, k1), _get(settings, k2)
    if a + b <= limit:
        return None
    return Conflict((k1, k2), (a, b), why, ((k1, f"≤ {limit - b:g}"), (k2, f"≤ {limit - a:g}")))


def _periods(settings: Settings, key: str, rates: tuple[str, ...], n: float, why: str
             ) -> Conflict | None:
    """`key` (s) ≥ n × the longest period of `rates` (Hz)."""
    need = n * max(1.0 / _get(settings, r) for r in rates)
    value = _get(settings, key)
    if value >= need:
        return None
    allowed = [(key, f"≥ {need:.3g}"), *((r, f"≥ {n / value:.3g}") for r in rates)]
    return Conflict((key, *rates), (value, *(_get(settings, r) for r in rates)), why,
                    tuple(allowed))


def _reference_trackable(settings: Settings) -> Conflict | None:
    """At the reference's top speed the thrusters still give its top acceleration, both ways
    (an acceleration given as a fraction of the capability is trackable by construction)."""
    m, th, ref = settings.vehicle.model, settings.vehicle.thrusters, settings.reference
    if ref.accel_fraction > 0.0:
        return None  # speeding up tapers with the drag: never more than full thrust gives
    # what full thrust leaves for acceleration after the buoyancy, in the weaker direction
    spare = min(m.gamma * th.t_max + m.delta, -m.gamma * th.t_min - m.delta)
    top = max(m.terminal_speed(th.t_max), -m.terminal_speed(th.t_min), 1e-9)
    v_key = "reference.speed_fraction" if ref.speed_fraction > 0.0 else "reference.max_speed_mps"
    v = ref.speed_fraction * top if ref.speed_fraction > 0.0 else ref.max_speed_mps
    a = ref.max_accel_mps2

    def left(speed: float) -> float:  # drag (α, β ≤ 0) eats into it as the speed grows
        return spare + m.alpha * speed + m.beta * speed * speed

    if left(v) >= a:
        return None
    if spare <= a:
        v_top = 0.0  # no speed leaves that much: the acceleration itself is out of reach
    elif m.beta < 0.0:
        v_top = (-m.alpha - math.sqrt(m.alpha ** 2 - 4.0 * m.beta * (spare - a))) / (2 * m.beta)
    else:
        v_top = (spare - a) / -m.alpha if m.alpha < 0.0 else math.inf
    if v_key == "reference.speed_fraction":
        v_top = v_top / top
    return Conflict(
        (v_key, "reference.max_accel_mps2"), (_get(settings, v_key), a),
        f"at {v:.3g} m/s the thrusters (vehicle.thrusters, vehicle.model) leave "
        f"{max(left(v), 0.0):.3g} m/s² of acceleration, less than the reference asks",
        ((v_key, f"≤ {v_top:.3g}" if v_top > 0 else "none: lower reference.max_accel_mps2"),
         ("reference.max_accel_mps2", f"≤ {max(left(v), 0.0):.3g}")))


def _leader_in_fleet(settings: Settings) -> Conflict | None:
    """The leader index names a vehicle of the fleet other than this one."""
    f, me = settings.formation, settings.vehicle.name
    if f.leader == 0:
        return None
    keys = ("formation.leader", "formation.fleet")
    if f.leader > len(f.fleet):
        return Conflict(keys, (f.leader, len(f.fleet)),
                        f"leader {f.leader} is past the fleet of {len(f.fleet)}",
                        (("formation.leader", f"≤ {len(f.fleet)}"),
                         ("formation.fleet", f"at least {f.leader} names")))
    if f.fleet[f.leader - 1] == me:
        return Conflict(keys, (f.leader, len(f.fleet)),
                        f"leader {f.leader} is this vehicle ({me}): a cycle",
                        (("formation.leader", f"not {f.leader}"),
                         ("formation.fleet", f"{me} elsewhere")))
    return None


@dataclass(frozen=True)
class Rule:
    """One rule across fields: what it requires (for the docs) and its check."""

    fields: str
    requires: str
    check: Callable[[Settings], Conflict | None]


_SENSORS, _TICK = "mavlink.sensor_rate_hz", "mavlink.tick_hz"
_N, _F = SAMPLES_PER_TIMEOUT, FROZEN_MIN_SAMPLES
RULES: tuple[Rule, ...] = (
    Rule("`safety.surface_margin_m`, `safety.max_depth_m`",
         f"surface_margin_m ≤ max_depth_m − {SURFACING_MIN_DEPTH_M:g} m: a max-depth climb ends "
         "at max_depth_m − surface_margin_m; at or above the surface it never ends",
         lambda s: _at_most(s, "safety.surface_margin_m", "safety.max_depth_m",
                            "a max-depth climb ends at max_depth_m − surface_margin_m, which "
                            f"must be at least {SURFACING_MIN_DEPTH_M:g} m deep or it never "
                            "ends", SURFACING_MIN_DEPTH_M)),
    Rule("`safety.min_altitude_m`, `safety.altitude_hysteresis_m`",
         f"min_altitude_m + altitude_hysteresis_m ≤ {MAX_ALTITUDE_M:g} m: the bottom-clearance "
         "hold releases only for a target that high, and no altitude target goes beyond",
         lambda s: _sum_at_most(s, "safety.min_altitude_m", "safety.altitude_hysteresis_m",
                                MAX_ALTITUDE_M,
                                "the bottom-clearance hold keeps min_altitude_m + "
                                "altitude_hysteresis_m and releases only for a target that "
                                f"high, at most {MAX_ALTITUDE_M:g} m")),
    Rule("`safety.surface_speed_mps`, `safety.max_vertical_speed_mps`",
         "surface_speed_mps ≤ max_vertical_speed_mps: a max-depth climb faster than the "
         "overspeed limit would be braked by it",
         lambda s: _at_most(s, "safety.surface_speed_mps", "safety.max_vertical_speed_mps",
                            "a max-depth climb at surface_speed_mps must not exceed the "
                            "overspeed limit")),
    Rule("`reference.max_speed_mps`, `reference.max_accel_mps2`, `[vehicle.model]`, "
         "`[vehicle.thrusters]`",
         "at the reference's top speed, full thrust less the buoyancy and the drag still gives "
         "its top acceleration, up and down: the believed vehicle can follow its reference",
         _reference_trackable),
    Rule("`safety.depth_timeout_s`, `mavlink.sensor_rate_hz`",
         f"depth_timeout_s ≥ {_N} / sensor_rate_hz: else every gap between samples is stale",
         lambda s: _periods(s, "safety.depth_timeout_s", (_SENSORS,), _N,
                            f"depth must be allowed to age {_N} sample periods, or every gap "
                            "between samples is stale")),
    Rule("`safety.altitude_timeout_s`, `mavlink.sensor_rate_hz`",
         f"altitude_timeout_s ≥ {_N} / sensor_rate_hz: else every gap between samples is lost",
         lambda s: _periods(s, "safety.altitude_timeout_s", (_SENSORS,), _N,
                            f"altitude must be allowed to age {_N} sample periods, or every "
                            "gap between samples is lost")),
    Rule("`observer.max_coast_s`, `mavlink.sensor_rate_hz`, `mavlink.tick_hz`",
         f"max_coast_s ≥ {_N} × the longer of the sample and tick periods: else the filter is "
         "unhealthy between samples",
         lambda s: _periods(s, "observer.max_coast_s", (_SENSORS, _TICK), _N,
                            f"the filter must coast {_N} sample and tick periods, or it is "
                            "unhealthy between samples")),
    Rule("`observer.max_altitude_coast_s`, `mavlink.sensor_rate_hz`, `mavlink.tick_hz`",
         f"max_altitude_coast_s ≥ {_N} × the longer of the sample and tick periods",
         lambda s: _periods(s, "observer.max_altitude_coast_s", (_SENSORS, _TICK), _N,
                            f"the altitude estimate must coast {_N} sample and tick periods, "
                            "or it is unhealthy between samples")),
    Rule("`safety.depth_frozen_s`, `mavlink.sensor_rate_hz`",
         f"depth_frozen_s ≥ {_F} / sensor_rate_hz: fewer identical samples are no evidence of a "
         "frozen sensor, and a still vehicle would fail safe",
         lambda s: _periods(s, "safety.depth_frozen_s", (_SENSORS,), _F,
                            f"a frozen sensor needs {_F} identical samples, or a still vehicle "
                            "reads as frozen")),
    Rule("`formation.leader`, `formation.fleet`, `vehicle.name`",
         "leader is 0 or the position of another vehicle in fleet: a vehicle cannot lead "
         "itself", _leader_in_fleet),
)


def conflicts(settings: Settings) -> list[Conflict]:
    """Every rule of `RULES` that `settings` breaks: fields in range alone, fatal together."""
    found = (rule.check(settings) for rule in RULES)
    return [c for c in found if c is not None]


def rules_markdown() -> str:
    """The rules across fields as a Markdown table (for `docs/configuration.md`)."""
    rows = ["| fields | requirement |", "|---|---|"]
    rows += [f"| {r.fields} | {r.requires} |" for r in RULES]
    return "\n".join(rows)


class ConflictError(ConfigError):
    """Settings that are fatal together; `conflicts` holds each pair for a short refusal."""

    def __init__(self, found: list[Conflict]) -> None:
        super().__init__("; also ".join(str(c) for c in found))
        self.conflicts = found


def check_together(settings: Settings) -> Settings:
    """`settings` when no fields conflict; else `ConflictError` naming every conflict."""
    found = conflicts(settings)
    if found:
        raise ConflictError(found)
    return settings
