"""What happened on the vehicle, told in order: the status texts of the autopilot and of the
service, and the autopilot's arming as its heartbeat says, each as its own line of the demo's
output as it arrives. (The demo used to say "engage: accepted" and then show two stale
"cannot engage" texts on its live line, while the SITL had disarmed itself and been re-armed
without a word: issue #15.)"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from protocol.mavlink.dialect import MAV_MODE_FLAG_SAFETY_ARMED


class Heard(Protocol):
    """What a ground-station client has heard of its component (`gcs.client.Snapshot`)."""

    heartbeat: Any
    texts: list[str]


def armed(heartbeat: Any) -> bool | None:
    """The arming a HEARTBEAT reports (None: no heartbeat yet)."""
    if heartbeat is None:
        return None
    return bool(int(heartbeat.base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)


class Narrator:
    """Tells each source's new status texts, and the arming changes of the sources that
    `watch_arming`, through `say` — once each, in the order `tell` finds them."""

    def __init__(self, sources: Sequence[tuple[str, Heard, bool]],
                 say: Callable[[str], None]) -> None:
        """`sources`: (name, what its client heard, watch_arming)."""
        self.sources = list(sources)
        self.say = say
        self._told = [0] * len(self.sources)
        self._armed: list[bool | None] = [None] * len(self.sources)

    def tell(self) -> None:
        """Say what is new since the last call."""
        for i, (name, heard, watch) in enumerate(self.sources):
            texts = heard.texts
            for text in texts[self._told[i]:]:
                self.say(f"  {name}: {text}")
            self._told[i] = len(texts)
            now = armed(heard.heartbeat) if watch else None
            if now is not None and now != self._armed[i]:
                if self._armed[i] is not None or not now:  # (armed at first sight: as asked)
                    self.say(f"  {name}: {'armed' if now else 'disarmed'} (its heartbeat)")
                self._armed[i] = now
