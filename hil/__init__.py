"""``qcar-bench``: the HIL bench that runs qcar-ctrl and qcar-plant against each other and scores the run."""
