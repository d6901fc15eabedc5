"""The wire: MAVLink links and microservices, thruster sinks, the recorder, Zenoh telemetry."""
