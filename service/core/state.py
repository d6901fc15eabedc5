"""`CoreState`: everything the control core remembers between ticks, as one explicit value.

The tick (service/core/tick.py) and the operator requests (service/core/modes.py) are functions
of (settings, state, inputs); this is the state: the observer's x and P, the reference, the
controller's memory, the envelope's latches, the mode and the targets, and the monitors. It can
be copied (`copy()`, sharing only the immutable settings), snapshotted (`snapshot()`, a plain
bit-exact value) and compared (`==` compares snapshots), so replay can fork the core at any tick
and a test can ask whether two cores are in the same state.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mypy_extensions import mypyc_attr

from config.settings import Settings
from config.types import Event, Frame, Mode, formation_controller
from service.core.controllers import Controller, ManoeuvreController, make_controller
from service.core.envelope import Envelope
from service.core.formation import FormationState
from service.core.observer import Observer
from service.core.reference import ReferenceGenerator, reference_limits


@mypyc_attr(serializable=True)
@dataclass
class Targets:
    """The operator's targets."""

    depth: float | None = None
    altitude: float | None = None


@mypyc_attr(serializable=True)
@dataclass
class DepthWatch:
    """The frozen-depth monitor: since the reading last changed, was thrust acting, and how
    far does the heave model say the vehicle has moved (speed and travel, open loop)?"""

    last_value: float | None = None
    changed_t: float | None = None
    thrust_acted: bool = False
    last_t: float | None = None
    model_w: float = 0.0  # the model's heave speed since the reading last changed (m/s)
    model_travel: float = 0.0  # the model's travel since then (m)
    delta0: float = 0.0  # the observer's δ̂ when the reading last changed (m/s²)


@mypyc_attr(serializable=True)
@dataclass
class AltWatch:
    """The frozen-altimeter monitor: the last reading and the depth estimate when it came."""

    last_value: float | None = None
    changed_z: float | None = None
    frozen: bool = False


@mypyc_attr(serializable=True)
@dataclass
class Monitors:
    """What the monitors remember: the sensor watches, the tick clock, the runtime's faults."""

    depth: DepthWatch = field(default_factory=DepthWatch)
    altimeter: AltWatch = field(default_factory=AltWatch)
    last_t: float | None = None  # time of the previous tick
    last_altitude: float | None = None  # the last altimeter reading the observer took
    missed_ticks: int = 0  # periods missed by consecutive late ticks
    ap_mode: int | None = None  # autopilot mode when we engaged
    faults: int = 0  # runtime-supplied Reason bits the last tick saw (GCS_LOST among them)


@mypyc_attr(serializable=True)
@dataclass(eq=False)
class CoreState:
    """The control core's whole memory; `==` compares bit-exact snapshots."""

    settings: Settings  # the settings the parts below are configured with
    mode: Mode
    observer: Observer
    reference: ReferenceGenerator
    envelope: Envelope
    controller: Controller | None = None  # the law in force and its memory (or the manoeuvre)
    engaged: bool = False
    applied_thrust: float = 0.0
    latched: int = 0  # failsafe reasons that disengaged us, until the next engage
    targets: Targets = field(default_factory=Targets)
    monitors: Monitors = field(default_factory=Monitors)
    pending: list[Event] = field(default_factory=list)  # events for the next tick's output
    formation: FormationState = field(default_factory=FormationState)

    @classmethod
    def initial(cls, settings: Settings) -> CoreState:
        """The state of a core just configured: default mode, disengaged, nothing seen."""
        mode = Mode.for_controller(settings.controllers.default)
        return cls(settings=settings, mode=mode,
                   observer=Observer(settings.vehicle.model, settings.observer),
                   reference=ReferenceGenerator(settings.reference,
                                                limits=reference_limits(settings, mode.frame)),
                   envelope=Envelope(settings.safety, settings.vehicle.model,
                                     settings.vehicle.thrusters),
                   controller=make_law(settings, mode))

    # -- value semantics ------------------------------------------------------------------
    def copy(self) -> CoreState:
        """An independent copy (a fork); the immutable settings values are shared."""
        memo: dict[int, Any] = {}
        _share_frozen(self.settings, memo)
        _share_frozen(self.envelope.settings, memo)
        out: CoreState = copy.deepcopy(self, memo)
        return out

    def snapshot(self) -> tuple[Any, ...]:
        """A plain, hashable, bit-exact picture of the state (floats by their bits)."""
        snap: tuple[Any, ...] = _snap(self, set())
        return snap

    def __eq__(self, other: object) -> bool:
        """Two states are equal when their snapshots are."""
        if not isinstance(other, CoreState):
            return NotImplemented
        return self.snapshot() == other.snapshot()

    __hash__ = None  # type: ignore[assignment]  # mutable: compare, do not hash

    # -- small helpers every stage uses ----------------------------------------------------
    @property
    def frame(self) -> Frame:
        """The frame the current mode regulates (formation: its configured frame)."""
        mode = self.mode  # asked several times a tick: identity tests, no enum arithmetic
        if mode is Mode.ALTITUDE:
            return "altitude"
        if mode is Mode.FORMATION:
            return self.settings.formation.regulated
        return "depth"

    def target(self) -> float | None:
        """The current target in the current frame."""
        return self.targets.altitude if self.frame == "altitude" else self.targets.depth

    def emit(self, now: float, code: str, text: str, severity: int = 6) -> None:
        """Queue an event for the next tick's output."""
        self.pending.append(Event(now, code, text, severity))

    @property
    def manoeuvre(self) -> ManoeuvreController | None:
        """The identification manoeuvre, when it drives the thrusters."""
        c = self.controller
        return c if isinstance(c, ManoeuvreController) else None

    def drop_manoeuvre(self, now: float, why: str, severity: int = 5) -> bool:
        """Hand the thrusters back to the law beneath the manoeuvre and say so; False when
        no manoeuvre was flying. The hold after it is the caller's (modes.end_manoeuvre)."""
        m = self.manoeuvre
        if m is None:
            return False
        self.controller = m.inner
        self.emit(now, "manoeuvre", f"manoeuvre {why} after {m.elapsed(now):.0f} s"[:50],
                  severity)
        return True


def make_law(settings: Settings, mode: Mode) -> Controller | None:
    """The closed-loop controller of `mode` with the configured gains (None for OFF)."""
    if mode is Mode.OFF:
        return None
    name = mode.controller
    if mode is Mode.FORMATION:
        name = formation_controller(settings.formation.regulated)
    thr = settings.vehicle.thrusters
    return make_controller(name, settings.vehicle.model, settings.gains(name),
                           settings.controllers.bumpless_s, 1.0 / settings.mavlink.tick_hz,
                           (thr.t_min, thr.t_max))


def _share_frozen(value: object, memo: dict[int, Any]) -> None:
    """Mark a frozen dataclass tree as shared in a deepcopy memo (immutable: safe to share)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        memo[id(value)] = value
        for f in dataclasses.fields(value):
            _share_frozen(getattr(value, f.name), memo)
    elif isinstance(value, tuple):
        memo[id(value)] = value
        for v in value:
            _share_frozen(v, memo)


def _snap(value: object, seen: set[int]) -> Any:
    """The bit-exact plain value of `value` (see `CoreState.snapshot`)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return struct.pack("<d", value)
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, np.ascontiguousarray(value).tobytes())
    if isinstance(value, np.generic):
        return _snap(value.item(), seen)
    if isinstance(value, np.random.Generator):
        return ("rng", repr(value.bit_generator.state))
    if isinstance(value, (list, tuple, deque)):
        return (type(value).__name__, tuple(_snap(v, seen) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple(sorted((repr(k), _snap(v, seen)) for k, v in value.items())))
    if isinstance(value, type) or inspect.isroutine(value):
        return ("callable", getattr(value, "__qualname__", repr(value)))
    if id(value) in seen:
        return ("cycle", type(value).__name__)
    seen = seen | {id(value)}
    attrs = _attrs(value)
    return (type(value).__name__,
            tuple((k, _snap(v, seen)) for k, v in sorted(attrs.items())))


def _attrs(value: object) -> dict[str, Any]:
    """An instance's attributes: those a mypyc-compiled class lists in `__mypyc_attrs__`
    (they live outside any `__dict__`; the unset ones left out), and its `__dict__`'s."""
    names = getattr(type(value), "__mypyc_attrs__", ())
    attrs = {n: getattr(value, n) for n in names if not n.startswith("__") and hasattr(value, n)}
    attrs.update(getattr(value, "__dict__", {}))
    return attrs
