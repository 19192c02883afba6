"""One module per benchmark (discovered by :mod:`planner.bench`)."""
