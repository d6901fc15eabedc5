"""Vehicle description and typed settings: the physics and configuration every part shares."""

__version__ = "0.1.0"  # the package version (pyproject reads it; the status queryable says it)
