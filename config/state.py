"""Where one vehicle's persisted state lives, and the lock that keeps it to one service.

The state directory holds what must survive a restart — the surface calibration, accepted
parameter sets, the uploaded reference profile, recordings by default. It is
`[service].state_dir` when set (used as given), else systemd's `$STATE_DIRECTORY`, else
`$XDG_STATE_HOME/fathom/<vehicle>-<system id>` (`~/.local/state/fathom/medusa-1`): one
directory per vehicle, so one user's two services for two vehicles never share state. Two
services on the *same* state are refused: `StateLock` holds an exclusive `flock` on
`<state_dir>/lock` for the life of the process (the kernel drops it when the process dies,
however it dies), and the second service gets `StateLocked`, one line naming the directory
and the holder's pid.
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

from config.settings import Settings

LOCK_FILE = "lock"
LEGACY_FILES = ("params.json", "surface.json", "profile.json")  # what an older Fathom left
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def vehicle_key(settings: Settings) -> str:
    """The per-vehicle directory name: `<vehicle.name>-<mavlink.system_id>`, file-safe."""
    name = _UNSAFE.sub("_", settings.vehicle.name).strip("._") or "vehicle"
    return f"{name}-{settings.mavlink.system_id}"


def _xdg_base() -> Path:
    return Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state") / "fathom"


def state_dir(settings: Settings) -> Path:
    """The state directory of this vehicle: configured, else `$STATE_DIRECTORY` (systemd),
    else `$XDG_STATE_HOME/fathom/<vehicle>-<system id>`."""
    configured = settings.service.state_dir
    if configured:
        return Path(configured).expanduser()
    env = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if env:
        return Path(env)
    return _xdg_base() / vehicle_key(settings)


def legacy_note(settings: Settings) -> str | None:
    """A warning when state an older Fathom kept for every vehicle in `fathom/` itself is
    there and this vehicle's own directory has none of it (it is not taken over: which
    vehicle it belonged to is unknown)."""
    if settings.service.state_dir or os.environ.get("STATE_DIRECTORY"):
        return None
    base, mine = _xdg_base(), state_dir(settings)
    old = [f for f in LEGACY_FILES if (base / f).is_file() and not (mine / f).exists()]
    if not old:
        return None
    return (f"state of an older Fathom in {base} ({', '.join(old)}) is not used: state is "
            f"per vehicle now; move it into {mine} to keep it")


class StateLocked(Exception):
    """Another service holds this state directory."""


class StateLock:
    """An exclusive, non-blocking `flock` on `<directory>/lock`, held until `release()` or
    the process ends."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.path = directory / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock (creating the directory); StateLocked when another holds it,
        OSError when the directory cannot be made or the file opened."""
        self.directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise StateLocked(f"state directory {self.directory} is in use by another "
                              f"service (pid {holder}): one service per vehicle (set "
                              f"service.state_dir to run another)") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._fd = fd

    def release(self) -> None:
        """Drop the lock (the file stays: removing it would race a new holder)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
