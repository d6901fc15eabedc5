"""Depth the way ArduSub means it (issue #16, item 2), on the decoder alone: the boot-time zero
of VFR_HUD / GLOBAL_POSITION_INT is a placeholder, never a depth; BARO_SPEC_GRAV turns
ArduSub's depth into ours (its 9800 Pa/m against our ρ g), and both are said to the operator."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from config.settings import MavlinkSettings
from protocol.mavlink.autopilot import AutopilotDecoder, autopilot_depth_scale
from protocol.mavlink.frames import new_mavlink

HUD = dataclasses.replace(MavlinkSettings(), depth_source="vfr_hud", water_density=1024.0)
AP = new_mavlink(1, 1)


def _m(msg: Any) -> Any:
    msg.pack(AP)
    return msg


def _hud(depth: float) -> Any:
    return _m(AP.vfr_hud_encode(0, 0, 0, 0, -depth, 0))


def _decoder(settings: MavlinkSettings = HUD) -> tuple[AutopilotDecoder, list[str]]:
    notices: list[str] = []
    d = AutopilotDecoder(settings, lambda: 1013.25, lambda text, sev: notices.append(text),
                         lambda: None)
    return d, notices


def test_the_boot_zero_is_no_depth_until_the_first_real_reading() -> None:
    d, notices = _decoder()
    for k in range(5):
        m = d.decode(_hud(0.0), 0.1 * k)
        assert m is not None and not m.valid
    assert d.depth_placeholder and d.last_depth_t is None
    assert notices == ["autopilot depth 0: no EKF origin yet, waiting"]  # said once
    m = d.decode(_hud(0.14), 1.0)
    assert m is not None and m.valid and m.value == pytest.approx(0.14, abs=1e-6)
    assert not d.depth_placeholder and notices[-1] == "autopilot depth valid: EKF origin set"
    m = d.decode(_hud(0.0), 1.1)  # once live, a true 0 m is a depth
    assert m is not None and m.valid and m.value == 0.0


def test_a_reboot_makes_the_zero_a_placeholder_again() -> None:
    d, _ = _decoder()
    hb = _m(AP.heartbeat_encode(12, 3, 209, 19, 4))
    d.decode(hb, 0.0)
    assert d.decode(_hud(3.0), 0.5).valid  # type: ignore[union-attr]
    d.decode(hb, 10.0)  # a 10 s heartbeat gap: a reboot
    m = d.decode(_hud(0.0), 10.1)
    assert m is not None and not m.valid and d.depth_placeholder


def test_global_position_int_zero_is_a_placeholder_too() -> None:
    d, _ = _decoder(dataclasses.replace(HUD, depth_source="global_position"))
    zero = _m(AP.global_position_int_encode(1000, 0, 0, 0, 0, 0, 0, 0, 0))
    m = d.decode(zero, 0.0)
    assert m is not None and not m.valid


def test_pressure_depth_is_never_a_placeholder() -> None:
    d, _ = _decoder(MavlinkSettings())
    m = d.decode(_m(AP.scaled_pressure2_encode(1000, 1013.25, 0.0, 2000)), 0.0)
    assert m is not None and m.valid and m.value == 0.0


def test_baro_spec_grav_scales_ardusub_depth_to_ours() -> None:
    # ArduSub's SITL water is 1024 kg/m³ while it divides by 9800 Pa/m: 2.5 % too deep
    scale = autopilot_depth_scale(1.0, 1024.0, 9.80665)
    assert scale is not None and scale == pytest.approx(9800.0 / (1024.0 * 9.80665))
    assert scale == pytest.approx(0.9759, abs=1e-4)
    assert autopilot_depth_scale(0.0, 1024.0, 9.8) is None
    assert autopilot_depth_scale(math.nan, 1024.0, 9.8) is None
    d, notices = _decoder()
    d.decode(_hud(0.2), 0.0)
    param = _m(AP.param_value_encode(b"BARO_SPEC_GRAV", 1.0, 9, 1, 0))
    assert d.decode(param, 0.1) is None
    assert d.autopilot_params["BARO_SPEC_GRAV"] == 1.0
    assert "x0.976" in notices[-1] and "BARO_SPEC_GRAV 1" in notices[-1]
    m = d.decode(_hud(5.0), 0.2)  # what ArduSub calls 5 m is 4.88 m of this water
    assert m is not None and m.value == pytest.approx(5.0 * scale, abs=1e-5)


def test_a_spec_grav_from_another_component_is_ignored() -> None:
    d, _ = _decoder()
    other = new_mavlink(1, 42)
    msg = other.param_value_encode(b"BARO_SPEC_GRAV", 1.0, 9, 1, 0)
    msg.pack(other)
    d.decode(msg, 0.0)
    assert d.depth_scale == 1.0
