"""The zenoh planning service (``crp serve``): key expressions (:mod:`.keys`), session
configuration incl. TLS (:mod:`.config`), the worker pool (:mod:`.pool`) and the queryable
(:mod:`.server`). Protocols are documented in docs/service.md."""

from planner.service.keys import PREFIX, plan_key, trajectory_key  # noqa: F401
