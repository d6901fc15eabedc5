"""Vehicle description and typed settings: the physics and configuration every part shares."""

from config import native as _native

__version__ = "0.1.0"  # the package version (pyproject reads it; the status queryable says it)

_native.choose()  # before any compiled module of the core loads (config/native.py)
