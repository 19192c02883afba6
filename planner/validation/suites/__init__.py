"""One module per validation suite (discovered by :mod:`planner.validation`)."""
