"""``qcar-mon``: a read-only live view of the controllers and plants on a CAN bus."""
