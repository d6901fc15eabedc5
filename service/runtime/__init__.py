"""The onboard daemon: the asyncio runtime wiring the MAVLink links and Zenoh to the core."""
