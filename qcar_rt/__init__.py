"""Small real-time helpers shared by the controller service and the emulator (stdlib only)."""
