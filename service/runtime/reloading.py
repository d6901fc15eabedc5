"""SIGHUP on the running service: re-read the config (with the command line's `--set` and
the persisted FTH_* parameters laid over it, as at start), apply the safe changes, refuse the
rest (`service.runtime.reload` decides which), and say the outcome."""

from __future__ import annotations

import logging

from config.load import load, with_overrides
from config.schema import ConfigError
from config.types import Severity
from protocol.mavlink.gcs_services import load_parameters
from protocol.mavlink.identity import fit
from service.runtime import journal
from service.runtime.host import Host
from service.runtime.reload import applied, plan_reload

log = logging.getLogger("fathom.runtime")



def reload_config(host: Host, config_path: str | None, overrides: dict[str, object]) -> None:
    """One reload; the running settings stay when the new file does not load."""
    host.notifier.reloading()
    try:
        new = load(config_path)
        if overrides:
            new = with_overrides(new, overrides)
        new, _, _ = load_parameters(new)
        planned, refused = plan_reload(host.settings, new)
    except ConfigError as exc:
        host.say(fit(f"reload refused: {exc}"), Severity.WARNING, "reload")
        log.warning("reload refused: %s", exc)
    else:
        changed = applied(host.settings, planned)
        host.port.apply_settings(planned)
        journal.set_level(planned.service.log_level)
        for line in changed:
            log.info("reload: applied %s", line, extra={"event": "reload_applied"})
        for line in refused:
            log.warning("reload: %s", line, extra={"event": "reload_refused"})
        host.say(f"reloaded: {len(changed)} applied, {len(refused)} refused",
                 Severity.NOTICE, "reload")
    host.notifier.ready()
