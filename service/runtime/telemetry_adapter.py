"""Turns the core's per-tick `TelemetryRecord` into the Zenoh wire sample (protocol schema),
and the online identifier's estimate into its wire message.

The core knows nothing of the wire and the protocol layer may not import the service, so the
translation lives here, on the service side, and is the only place that knows both.
"""

from __future__ import annotations

from config.types import TelemetryRecord
from protocol.telemetry_schema import IdentificationMessage, LinkHealth, TelemetrySample
from service.core.ident.online import OnlineEstimate


def sample_from_record(record: TelemetryRecord, link_health: LinkHealth) -> TelemetrySample:
    """The wire sample of one tick's record with the runtime's view of its links."""
    est = record.estimate
    ref = record.reference
    return TelemetrySample(
        t=record.t, mode=int(record.mode), engaged=record.engaged,
        frame_altitude=ref is not None and ref.frame == "altitude",
        depth=record.depth, altitude=record.altitude,
        depth_est=est.z if est else None, altitude_est=est.altitude if est else None,
        velocity=est.w if est else None, delta=est.delta if est else None,
        depth_std=est.z_std if est else None,
        r=ref.r if ref else None, r_dot=ref.r_dot if ref else None,
        r_ddot=ref.r_ddot if ref else None, target=ref.target if ref else None,
        thrust_n=record.thrust_n, rpm_pct=record.rpm_pct, reasons=record.reasons,
        estimate_healthy=bool(est and est.healthy),
        altitude_healthy=bool(est and est.altitude_healthy),
        depth_rejected=record.depth_rejected, altitude_rejected=record.altitude_rejected,
        link=link_health)


def identification_from_estimate(est: OnlineEstimate, rows: int) -> IdentificationMessage:
    """The wire message of the online identifier's estimate (the publisher numbers it)."""
    return IdentificationMessage(seq=0, t=est.t, theta=est.theta, stderr=est.stderr,
                                 confident=est.confident, drift=est.drift,
                                 drifting=est.drifting, rows=rows, data_s=est.data_s)
