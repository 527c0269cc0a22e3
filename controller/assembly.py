"""The controller service assembled once: :func:`build_service`, for ``qcar-ctrl`` and the in-process bench alike.

The service is the loop (:class:`controller.service.Service`) with what runs beside it:
the housekeeping thread (journal lines, sd_notify watchdog and status, gains reloads), the
optional bus log's writer thread and the optional telemetry publisher. :func:`build_service`
builds them in order and, whatever ends the block (a return, an exception, a signal), tears
them down in reverse: housekeeping stopped and joined, the bus log flushed, telemetry
closed, the bus shut down. The loop itself always ends in zero force (``Service.run``).

Threads: the loop thread is the caller's (``qcar-ctrl`` runs it on the main thread at the
loop priority); every helper built here is started after the caller's real-time settings,
so it inherits their CPU set and the priority below the loop (:mod:`qcar_rt.rtsetup`).
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from controller.sdnotify import Notifier
from controller.service import PROFILE_STAGES, Housekeeping, Service
from qcar_rt.cycleprofile import CycleProfile

if TYPE_CHECKING:
    import can

    from controller.core import SuspensionController
    from telemetry.publisher import Telemetry


@dataclass
class Assembly:
    """A built service: the loop and its helpers (see :func:`build_service`)."""

    service: Service
    housekeeping: Housekeeping
    notifier: Notifier
    telemetry: Telemetry | None
    log_bus: str | None
    #: set at teardown: frames the bus log's writer dropped (None: no bus log)
    bus_log_dropped: int | None = None
    _extra: dict[str, Any] = field(default_factory=dict)

    def stats(self) -> dict[str, Any]:
        """The service's statistics with the helpers' (``--stats-json``); after the block, all of them."""
        svc, hk = self.service, self.housekeeping
        stats = svc.stats()
        stats["watchdog_kicks"] = hk.watchdogs
        stats["reloads"] = hk.reloads
        stats["gains_switches"] = svc.ctrl.gains_switches
        if self.telemetry is not None:
            stats["telemetry"] = self.telemetry.stats()
        if svc.bus_log is not None:
            stats["bus_log"] = {"path": self.log_bus, "written": svc.bus_log.written, "dropped": self.bus_log_dropped}
        stats.update(self._extra)
        return stats


@contextmanager
def build_service(ctrl: SuspensionController, bus: can.BusABC, log: logging.Logger, *,
                  telemetry: Telemetry | None = None, fixed_phase: bool = False, fd: bool = False,
                  lockstep: bool = False, profile_cycle: bool = False, log_bus: str | None = None,
                  log_channel: str = "", gains_path: str | None = None, allow_uncertified: bool = False,
                  notifier: Notifier | None = None) -> Iterator[Assembly]:
    """The service on ``bus`` with its helpers started, torn down in reverse when the block ends.

    ``bus`` and ``telemetry`` are the assembly's from here on (it shuts them down). ``log_bus`` is a file for
    every frame read and sent (:class:`can_db.buslog.BusLog`; its :class:`~can_db.buslog.BusLogError` is raised
    before anything starts). ``notifier`` defaults to systemd's ``$NOTIFY_SOCKET`` (none: no messages).
    """
    with ExitStack() as stack:
        stack.callback(bus.shutdown)
        if telemetry is not None:
            stack.callback(telemetry.close)
        svc = Service(ctrl, bus, telemetry, fixed_phase=fixed_phase, fd=fd, lockstep=lockstep)
        if profile_cycle:
            svc.profile = CycleProfile(PROFILE_STAGES)
        note = notifier if notifier is not None else Notifier()
        stack.callback(note.close)
        a = Assembly(svc, Housekeeping(svc, note, log, gains_path=gains_path, allow_uncertified=allow_uncertified),
                     note, telemetry, log_bus)
        if log_bus:
            from can_db.buslog import BusLog

            svc.bus_log = BusLog(log_bus, log_channel)

            def close_log() -> None:
                assert svc.bus_log is not None
                a.bus_log_dropped = svc.bus_log.close()
                if a.bus_log_dropped:
                    log.warning(f"bus log {log_bus}: {a.bus_log_dropped} frames dropped (the writer fell behind)")

            stack.callback(close_log)
        hk = a.housekeeping
        hk.start()

        def stop_housekeeping() -> None:
            hk.stop.set()
            hk.join(timeout=1.0)
            a._extra["gc_cycles_at_end"] = gc.collect()  # reference cycles the run left (collection was off)

        stack.callback(stop_housekeeping)
        yield a
