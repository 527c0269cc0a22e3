"""qcar-ctrl: the real-time controller service (see DESIGN.md, Service behaviour)."""
