"""``host study``: the paper's statistics and metrics (more to come in this package)."""
