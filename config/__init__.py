"""Vehicle description and typed settings: the physics and configuration every part shares."""
