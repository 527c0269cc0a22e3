"""Whether a gains file may drive the actuator: its certificate re-checked, or uncertified gains allowed.

Shared by ``qcar-ctrl`` (at start-up) and ``qcar-bench`` (before it starts anything),
so both refuse the same files with the same line.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from controller.core import ConfigError
from qcar_model.gainsfile import GainsFile


def check_trust(gains: GainsFile, allow_uncertified: bool, say: Callable[[str], None]) -> bool:
    """Re-check the certificate (numpy: the LMIs of ``qcar-synth verify``); True when it holds.

    A file that claims a certificate that does not hold is refused; uncertified gains
    run only when allowed, with a warning through ``say``.

    Raises
    ------
    ConfigError
        Naming the file: the certificate does not hold, or the gains are uncertified
        and not allowed.
    """
    from synth.verify import certificate_problem

    if gains.design.certified or "certificate" in gains.raw:
        t = time.perf_counter()
        problem = certificate_problem(gains)
        if problem is not None:
            raise ConfigError(f"{gains.path}: certificate does not hold: {problem}")
        say(f"certificate re-checked: every LMI holds ({(time.perf_counter() - t) * 1e3:.0f} ms)")
        return True
    if not allow_uncertified:
        raise ConfigError(f"{gains.path}: gains are not certified (no [certificate]); "
                          "--allow-uncertified (or allow_uncertified = true) runs them anyway")
    say(f"WARNING: {gains.path}: running UNCERTIFIED gains (--allow-uncertified): no H-infinity guarantee")
    return False
