"""Key expressions of the product (DESIGN.md, "Service"): everything lives under
``crp/@v1/<robot>/``. ``@v1`` is a verbatim chunk, so a v2 peer never matches v1 wildcards."""

from __future__ import annotations

import re

PREFIX = "crp/@v1"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_chunk(name: str, what: str = "robot") -> str:
    """A robot or executor id usable as one key-expression chunk (no '/', '*', '$', '#', '?')."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{what} {name!r}: use letters, digits, '.', '_' and '-' only (it is a zenoh key chunk)")
    return name


def plan_key(robot: str) -> str:
    return f"{PREFIX}/{check_chunk(robot)}/plan"


def service_plan_key(robot: str, service_id: str) -> str:
    """One service's own plan queryable ``crp/@v1/<robot>/plan/<service id>``: a query there
    reaches that service only (the shared key reaches every service: fail-over, not spreading)."""
    return f"{plan_key(robot)}/{check_chunk(service_id, 'service id')}"


def trajectory_key(robot: str) -> str:
    return f"{PREFIX}/{check_chunk(robot)}/trajectory"


def planner_token(robot: str, service_id: str) -> str:
    return f"{PREFIX}/{check_chunk(robot)}/planner/{check_chunk(service_id, 'service id')}"


def executor_key(robot: str, executor_id: str) -> str:
    return f"{PREFIX}/{check_chunk(robot)}/executor/{check_chunk(executor_id, 'executor id')}"


def executor_state_key(robot: str, executor_id: str) -> str:
    return executor_key(robot, executor_id) + "/state"


def executor_cmd_key(robot: str, executor_id: str) -> str:
    return executor_key(robot, executor_id) + "/cmd"


def executor_load_key(robot: str, executor_id: str) -> str:
    """Acknowledged delivery of one signed trajectory to one executor (a query it answers)."""
    return executor_key(robot, executor_id) + "/load"


def executors_selector(robot: str) -> str:
    return f"{PREFIX}/{check_chunk(robot)}/executor/*"
