"""Telemetry: batched samples over eclipse-zenoh, recorded to rerun ``.rrd`` files.

Key expressions ``qcar/<vehicle>/<corner>/<ctrl|plant>/<stream>``. The real-time
loops only append to bounded buffers (:class:`telemetry.publisher.Telemetry`); a
thread publishes with congestion control DROP. zenoh and rerun are optional
dependencies (extras ``telemetry`` and ``record``), imported where they are used.
"""
