"""Fitting a mechanics model to recorded data: one home for calibration and for the fits the
diagnosis makes.

Modules: :mod:`~planner.fitting.registration` (Kabsch, rotation vectors, markers placed through a
registration and its Jacobian columns), :mod:`~planner.fitting.context` (the effects' sample
context of a dataset), :mod:`~planner.fitting.inputs` (input effects in a calibration),
:mod:`~planner.fitting.kernels` (batched mechanics with role derivatives),
:mod:`~planner.fitting.predict` (marker prediction: a model's own parameters, or a kernel with
effects), :mod:`~planner.fitting.identifiability`, :mod:`~planner.fitting.calibrate`
(:class:`CalibrationOptions`, :func:`calibrate`, :class:`Calibration`, the error tables) and
:mod:`~planner.fitting.output` (calibrated description and sidecar, plot, text table).
Nothing here imports :mod:`planner.diagnosis`.
"""
