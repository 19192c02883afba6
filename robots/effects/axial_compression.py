"""``axial_compression``: the backbone shortens under the tendons' pull. Each section's strain is
c times the tension of the tendons running through it (those ending in it or beyond). With its bend
angles unchanged a shortened arc is the arc scaled about its start, so the shape of an inextensible
model at its stations maps linearly to the compressed shape; under displacement control each
tendon's command also loses the shortening of the sections it crosses."""

from __future__ import annotations

import numpy as np

from robots.effects.base import Effect, ModelState, SampleContext
from robots.models.base import ParamSpec


class AxialCompression(Effect):
    name = "axial_compression"
    summary = "backbone shortening of each section proportional to the tension running through it"
    actuations = ("tension", "displacement")
    order = 45
    rank = 40
    uses_state = True

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        return {"strain_per_newton": ParamSpec(0.0, 0.0, 0.005, "1/N", doc="axial strain per N of tendon tension")}

    def applicable(self, ctx: SampleContext) -> str | None:
        reason = super().applicable(ctx)
        if reason is None and (ctx.section_of is None or ctx.section_ends is None):
            return "needs tendons routed along a rod"
        return reason

    def _strain(self, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        """(N, m) strain per section."""
        T = np.maximum(state.tension, 0.0)
        m = len(ctx.section_ends)
        crossing = np.array([[ctx.section_of[i] >= k for k in range(m)] for i in range(ctx.n)], dtype=float)  # (n, m)
        return np.clip(float(p["strain_per_newton"]) * (T @ crossing), 0.0, 0.5)

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        if ctx.actuation != "displacement":
            return u
        eps = self._strain(ctx, p, state)                                   # (N, m)
        ends = np.asarray(ctx.section_ends, float)
        lengths = np.diff(np.r_[0.0, ends])
        cum = np.cumsum(eps * lengths[None, :], axis=1)                      # shortening up to each section end
        return u - cum[:, ctx.section_of]

    def output(self, ctx: SampleContext, p: dict, state: ModelState, stations: list[float]) -> np.ndarray:
        eps = self._strain(ctx, p, state)
        ends = [float(e) for e in ctx.section_ends]
        st = np.asarray(stations, float)
        idx = {e: int(np.argmin(np.abs(st - e))) for e in ends}
        S = len(stations)
        C = np.broadcast_to(np.eye(S), (ctx.N, S, S)).copy()
        for a, s in enumerate(st):
            K = next((k for k, e in enumerate(ends) if s <= e + 1e-12), len(ends) - 1)
            start = ends[K - 1] if K > 0 else 0.0
            C[:, a, a] -= eps[:, K]
            if K > 0:
                C[:, a, idx[start]] += eps[:, K]
            for k in range(K):
                C[:, a, idx[ends[k]]] -= eps[:, k]
                if k > 0:
                    C[:, a, idx[ends[k - 1]]] += eps[:, k]
        return C

    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        co = float(features.get("co_pull_fraction", 0.0))
        if co > 0.1:
            return 1.0, f"{100 * co:.0f} % of samples pull several tendons at once"
        return 0.4, "few samples pull several tendons at once (compression barely bends)"
