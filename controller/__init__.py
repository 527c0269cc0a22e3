"""qcar-ctrl: the real-time controller service (docs/architecture.md)."""
