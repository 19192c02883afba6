"""The application: paths, the planning pipeline, trajectories, the zenoh service and executor,
sim-to-real diagnosis and the ``crp`` command line."""
