"""MAVLink: asyncio links, message mapping, thruster sinks and the component's microservices."""
