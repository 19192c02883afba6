"""Sim-to-real gap diagnosis: detect -> localise -> identify -> report.

Given a recorded dataset (``crp-dataset/1``) and a robot description, :func:`diagnose` calibrates
the bare mechanics (backbone stiffness and the registration of base and markers) on train trials,
measures the gap on held-out trials against a noise floor from repeated measurements, localises it
(along the body, by motion direction, mount, command, time), then adds effects from
:mod:`robots.effects` one at a time (refit on train, score on validation) and reports on the
untouched test trials how far each accepted effect shrinks the gap. See ``docs/diagnosis.md``.

Modules: :mod:`~planner.diagnosis.context` (what the commands say), :mod:`~planner.diagnosis.split`,
:mod:`~planner.diagnosis.noise`, :mod:`~planner.diagnosis.fit` (staged fits on the split),
:mod:`~planner.diagnosis.identify` (greedy selection), :mod:`~planner.diagnosis.localise`,
:mod:`~planner.diagnosis.verdict`, :mod:`~planner.diagnosis.report` (formats only),
:mod:`~planner.diagnosis.run`. The batched mechanics (kernels) and
the kernel + effects + registration predictor live in :mod:`planner.fitting`.
"""

from planner.diagnosis.report import text_report, write_report  # noqa: F401
from planner.diagnosis.run import FORMAT, Diagnosis, diagnose  # noqa: F401
