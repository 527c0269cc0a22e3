"""Small helpers shared by every part (stdlib only at import): real time for the controller and the emulator, file
fields and checks, and the campaign executor (``campaign``: Dask imported only when a campaign runs on it)."""
