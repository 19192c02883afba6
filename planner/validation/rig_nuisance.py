"""A tracking rig's nuisance on a generator recording: what real marker data have and the
diagnosis must not take for an effect (issue 14).

* **coloured marker noise**: AR(1) along the sample stream of each trial, e_k = phi e_(k-1) +
  sqrt(1 - phi^2) sigma w_k (marginal standard deviation sigma, the case's ``noise``);
* **tracker lag**: the tracker sees the pose a fraction ``lag`` of a sample late, the linear
  interpolation (1 - lag) p_k + lag p_(k-1) of the noise-free poses within a trial;
* **dropped markers**: a share ``dropped`` of marker samples not seen (empty cells in samples.csv).

The recording is simulated noise-free by :func:`planner.validation.diagnosis_generator.simulate`
(same seed, same truth and registration) and the nuisance is added here, so the noise floor a
perfect model shows is still sqrt(3) sigma.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np

from planner.validation.diagnosis_generator import Case, simulate


def simulate_with_rig(case: Case, out: str | Path, ar: float = 0.0, lag: float = 0.0, dropped: float = 0.0,
                      seed: int | None = None) -> Path:
    """Write ``case`` with the rig's nuisance (AR(1) coefficient ``ar``, lag in samples, dropped
    share) and return its directory; ``case.info`` gets the nuisance it was given."""
    if not (0.0 <= ar < 1.0 and 0.0 <= lag <= 1.0 and 0.0 <= dropped < 1.0):
        raise ValueError("need 0 <= ar < 1, 0 <= lag <= 1, 0 <= dropped < 1")
    clean = replace(case, noise=0.0)
    path = simulate(clean, out)
    case.truth, case.info = clean.truth, dict(clean.info)
    rng = np.random.default_rng(case.seed + 7919 if seed is None else seed)
    with open(path / "samples.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    cols = [k for k, h in enumerate(header) if h.rsplit("_", 1)[-1] in ("x", "y", "z") and not h.startswith("act_")]
    P = np.array([[float(r[k]) for k in cols] for r in body])                     # (N, 3M)
    trial = [r[1] for r in body]
    first = np.r_[True, [trial[k] != trial[k - 1] for k in range(1, len(trial))]]
    prev = np.vstack([P[:1], P[:-1]])
    prev[first] = P[first]
    Y = (1.0 - lag) * P + lag * prev
    e = np.zeros(P.shape[1])
    for k in range(len(P)):
        w = rng.normal(0.0, case.noise, P.shape[1])
        e = w if first[k] else ar * e + np.sqrt(1.0 - ar * ar) * w
        Y[k] += e
    lost = rng.random((len(P), len(cols) // 3)) < dropped                        # whole markers
    for k, r in enumerate(body):
        for j, c in enumerate(cols):
            r[c] = "" if lost[k, j // 3] else repr(float(Y[k, j]))
    with open(path / "samples.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([header] + body)
    case.info.update({"noise_floor_m": float(case.noise * np.sqrt(3.0)), "ar": ar, "lag_samples": lag,
                      "dropped": float(lost.mean())})
    return path
