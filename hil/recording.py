"""What ``qcar-bench --record`` hands the recorder: the passive reference run and the recording's properties.

The passive run is the offline emulator on the bench's own scenario at the bench's
rate (same road, same seed, same masses and delay), so its samples fall on the same
``plant_time`` instants as the plant's telemetry and the two overlay exactly in the
viewer. It is written as ``OUT/passive.npz`` (the format ``qcar-record --passive``
reads: ``t`` and plant truth field names) before the run starts.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The reference run beside ``run.rrd``.
PASSIVE_FILE = "passive.npz"


def passive_series(scenario: Any, rate_hz: float) -> dict[str, NDArray[np.float64]]:
    """Frame-end samples of the passive car on ``scenario`` at ``rate_hz``: t, accel, stroke/tyre ratios, x1..x4."""
    from plant_emulator.offline import Passive, simulate
    from plant_emulator.physics import tire_load_ratio

    setup = replace(scenario.setup, period=1.0 / rate_hz)
    _, tr = simulate(setup, Passive(1), trace=True)
    assert tr is not None
    a = tr.arrays()
    t = np.asarray(a["t"], dtype=np.float64)
    x = np.asarray(a["x"], dtype=np.float64)[:, :, 0]  # (frames, 4) of the one lane
    v = setup.vehicle
    ms, mu = setup.masses.at(t)
    out = {"t": t, "accel": np.asarray(a["accel"], dtype=np.float64)[:, 0], "stroke_ratio": x[:, 0] / v.zmax,
           "tire_ratio": np.asarray(tire_load_ratio(v, x.T, ms, mu), dtype=np.float64)}
    out.update({f"x{i + 1}": x[:, i] for i in range(4)})
    return out


def write_passive(out: Path, scenario: Any, rate_hz: float) -> Path:
    """``OUT/passive.npz`` for ``qcar-record --passive``; its path."""
    path = out / PASSIVE_FILE
    np.savez(path, **passive_series(scenario, rate_hz))  # type: ignore[arg-type]
    return path


def recording_properties(scenario: Any, scenario_source: str, gains: Any, rate_hz: float) -> dict[str, str]:
    """The ``qcar`` property group of a bench recording: what tells two runs apart when opened side by side."""
    d = gains.design
    return {
        "scenario": scenario.name, "scenario_source": scenario_source, "seed": str(scenario.seed),
        "gains_file": gains.path, "gains_hash": gains.content_hash, "method": f"{d.method}/{d.variant}",
        "certified_gamma": f"{d.gamma:.6g}" if d.certified and d.gamma is not None else "not certified",
        "vehicle": gains.vehicle.name, "rate_hz": f"{rate_hz:g}", "passive": "offline, same scenario and seed",
    }
