"""Whether a gains file may drive the actuator: its certificate re-checked, or uncertified gains allowed.

Shared by ``qcar-ctrl`` (at start-up) and ``qcar-bench`` (before it starts anything),
so both refuse the same files with the same line.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from controller.core import ConfigError
from qcar_model.gainsfile import GainsFile


def check_trust(gains: GainsFile, allow_uncertified: bool, say: Callable[[str], None],
                warn: Callable[[str], None] | None = None) -> bool:
    """Re-check the certificate (numpy: the LMIs of ``qcar-synth verify``); True when it holds.

    A file that claims a certificate that does not hold is refused; uncertified gains
    run only when allowed, with a warning through ``warn`` (default ``say``).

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
    (warn or say)(f"WARNING: {gains.path}: running UNCERTIFIED gains (--allow-uncertified): no H-infinity guarantee")
    return False


def main(argv: list[str] | None = None) -> int:
    """``python -m controller.trust GAINS [--allow-uncertified]``: the reload check, in a process of its own.

    qcar-ctrl runs it on SIGHUP (spawned SCHED_OTHER) so that loading numpy, parsing
    TOML and re-checking the LMIs never hold the service's GIL; run by hand from a
    real-time shell, it drops the policy itself, after its imports. Prints
    ``certified|uncertified <content_hash>`` and exits 0, or one line on stderr and
    exits 2.
    """
    import argparse
    import os
    import sys

    try:  # inherited from the housekeeping thread (SCHED_FIFO): this is not real-time work
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    p = argparse.ArgumentParser(prog="qcar-ctrl-check", description="Check a gains file as qcar-ctrl would.")
    p.add_argument("gains")
    p.add_argument("--allow-uncertified", action="store_true")
    args = p.parse_args(argv)
    from qcar_model.gainsfile import GainsFileError, load_gains

    try:
        gains = load_gains(args.gains)
        certified = check_trust(gains, args.allow_uncertified, lambda m: None)
    except (GainsFileError, ConfigError) as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f"{'certified' if certified else 'uncertified'} {gains.content_hash}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
