"""A real-time program imports what it runs: python-can's MF4 backend only when an MF4 log is written.

python-can imports asammdf, the backend of its MF4 reader and writer (with pandas and pyarrow), on
``import can`` whenever asammdf is installed (qcar's ``mdf`` and ``dev`` extras). For ``qcar-ctrl`` that is
about 500 of its 950 modules and 85 MB of its memory (``mlockall`` locks every page of it), and 0.6 s of its
start-up here; in the VM tiers' guest, where each module is a file read over 9p under software emulation,
tens of seconds of each start. Neither service runs any of it unless it writes an MF4 bus log.

:func:`defer_mf4_backend`, called by the two service programs before anything imports ``can``, makes
``import asammdf`` fail (python-can then registers its MF4 classes without a backend). :func:`mf4_backend`
undoes it: every MF4 path in qcar calls it first (:mod:`can_db.buslog`), so a ``--log-bus run.mf4`` still
works. Library users are not affected: nothing defers unless a program asks.
"""

from __future__ import annotations

import importlib
import sys

#: The module python-can's ``can.io.mf4`` imports for its backend.
MF4_BACKEND = "asammdf"

_deferred = False


def defer_mf4_backend() -> bool:
    """Hide asammdf from the imports to come; True if it did (``can`` not imported yet, asammdf not loaded)."""
    global _deferred
    if "can" in sys.modules or MF4_BACKEND in sys.modules:
        return False
    sys.modules[MF4_BACKEND] = None  # type: ignore[assignment]  # the import system's "not importable" mark
    _deferred = True
    return True


def mf4_backend() -> None:
    """Make python-can's MF4 reader and writer usable again if :func:`defer_mf4_backend` hid their backend.

    ``can.io.mf4`` is run again in its own namespace, so the classes python-can registered (``can.Logger``'s
    suffix table holds them) see the backend through their module's globals. Without asammdf installed they
    still raise python-can's own error, which :func:`can_db.buslog.open_writer` turns into one line.
    """
    global _deferred
    if not _deferred:
        return
    _deferred = False
    if sys.modules.get(MF4_BACKEND, 0) is None:
        del sys.modules[MF4_BACKEND]
    mf4 = sys.modules.get("can.io.mf4")
    if mf4 is not None:
        importlib.reload(mf4)
