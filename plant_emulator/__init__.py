"""qcar-plant: the quarter-car emulator (physics, road, actuator delay and fault)."""
