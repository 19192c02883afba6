"""The executor daemon for the robot PC (``crp execute``): :mod:`.limits` (what the robot's own
description allows, and the whole-trajectory check), :mod:`.core` (state machine, control loop,
safe stops, log), :mod:`.node` (zenoh). Protocols in docs/service.md."""

from planner.executor.core import Executor  # noqa: F401
from planner.executor.limits import ExecutorLimits, Rejected  # noqa: F401
