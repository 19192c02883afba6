"""Report: the crp-diagnosis/1 object, and a readable report with plots. It only formats: the
verdict (:mod:`planner.diagnosis.verdict`) and the localisations are computed before it.

Everything reported as a gap is measured on the untouched test trials (the fit used train, the
selection validation). The JSON keeps the fixed keys of the issue (format, baseline, localization,
effects, verdict, residual_rmse_m) and adds what a reader needs to trust them: the noise-floor
method, the lack-of-fit test, what the protocol covered, every candidate tried and why it was kept
or not, the split and the model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from planner.diagnosis.fit import rms
from planner.diagnosis.verdict import EXPLAINED_RATIO, Verdict


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _effect_entries(fitter, stages, res, floor, tried, verdict) -> list[dict]:
    out = []
    fl = floor["value_m"]
    base = rms(res[(0, "test")])
    for k in range(1, len(stages)):
        st, prev = stages[k], stages[k - 1]
        new = [e for e in st.effects if e.name not in prev.names]
        if not new:
            continue
        e = new[0]
        before, after = rms(res[(k - 1, "test")]), rms(res[(k, "test")])
        trial = next((t for t in tried if t.name == e.name and t.accepted), None)
        ident = st.ident.get("parameters", {})
        std = {p: ident.get(f"{e.name}.{p}", {}).get("std") for p in st.effect_params(e)}
        attainable = base - fl
        out.append({
            "name": e.name, "params": st.effect_params(e),
            "heldout_rmse_before_m": before, "heldout_rmse_after_m": after,
            "shrink_pct": 100.0 * (before - after) / before if before > 0 else 0.0,
            "attainable_gap_closed_pct": 100.0 * (before - after) / attainable if attainable > 0 else 0.0,
            "param_std": std,
            "units": {p: spec.unit for p, spec in e.parameters(fitter.ctxs["train"]).items()},
            "val_rmse_before_m": math.sqrt(trial.val_mse_before) if trial else None,
            "val_rmse_after_m": math.sqrt(trial.val_mse_after) if trial else None,
            "consistency": trial.consistency if trial else None,
            "confidence": ("not confirmed on the test trials" if after >= before else
                           "confident" if verdict == "explained" else "tentative"),
            "summary": e.summary,
            "ambiguous_with": trial.ambiguous_with if trial else [],
            "separating_experiment": separating_experiment([e.name] + (trial.ambiguous_with if trial else [])),
        })
    return out


#: experiments that tell two effects apart (either order); a pair not listed gets the generic advice
SEPARATE = {frozenset(("backlash", "tendon_friction")): "minor loops at two load levels (a dead band keeps its "
                                                        "width, a capstan band grows with the load)",
            frozenset(("creep", "backlash")): "long holds after reversals (creep keeps drifting, play does not)",
            frozenset(("creep", "tendon_friction")): "long holds after reversals (creep keeps drifting, "
                                                     "friction sticks)",
            frozenset(("tendon_elasticity", "axial_compression")): "a marker at each section end under common-mode "
                                                                    "pulls (compression shortens, stretch bends less)",
            frozenset(("gravity", "calibration_offset")): "a second mount (gravity turns with it, zero offsets do not)",
            frozenset(("creep", "drive_damping")): "holds after fast and slow ramps (creep keeps moving beyond the "
                                                   "command, a damped drive catches up with it from behind)",
            frozenset(("backlash", "drive_damping")): "ramps at two speeds (a drive lag grows with the speed, a dead "
                                                      "band does not)",
            frozenset(("tendon_friction", "drive_damping")): "ramps at two speeds (a drive lag grows with the "
                                                             "speed, a friction band does not)"}


def separating_experiment(names: list[str]) -> str | None:
    """Which experiment would separate an ambiguity set (None for a single name)."""
    if len(names) < 2:
        return None
    advice = [SEPARATE.get(frozenset((names[0], other))) for other in names[1:]]
    return "; ".join(a or f"a protocol that excites {names[0]} but not {other} (see the coverage table)"
                     for a, other in zip(advice, names[1:]))


def _rig(prep, stages) -> dict:
    """The rig's timing, fitted with the registration in every stage (the final one reported)."""
    dt = np.diff(prep.ctx.t)
    dt = dt[dt > 0]
    delay = float(stages[-1].x.get("reg_delay", 0.0))
    std = stages[-1].ident.get("parameters", {}).get("reg_delay", {}).get("std")
    return {"delay_samples": delay, "delay_std_samples": std,
            "nominal_delay_samples": float(stages[0].x.get("reg_delay", 0.0)),
            "delay_s": delay * float(np.median(dt)) if dt.size else None,
            "how": "a fractional delay of the command stream (linear interpolation, 0 to 1 sample) fitted with the "
                   "registration, before any effect"}


def assemble(prep, fitter, stages, tried, res, floor, how, assignment, skipped, declared, kernel, verdict: Verdict,
             localization: dict, remaining_localization: dict | None, seconds: float) -> dict:
    """The crp-diagnosis/1 object from the diagnosis's results (the verdict and the localisations
    are computed before, in :func:`planner.diagnosis.run.diagnose`)."""
    fl = floor["value_m"]
    base = rms(res[(0, "test")])
    final = rms(res[(len(stages) - 1, "test")])
    effects = _effect_entries(fitter, stages, res, floor, tried, verdict.name)
    attainable = base - fl
    data = {
        "format": "crp-diagnosis/1",
        "baseline": {"heldout_rmse_m": base, "noise_floor_m": fl, "noise_floor_method": floor["method"],
                     "noise_floor_how": floor["how"],
                     "noise_autocorrelation": floor["candidates"]["holds"]["autocorrelation"],
                     "noise_floor_samples": floor["n"], "gap_ratio": base / fl, "lack_of_fit": verdict.lack_of_fit,
                     "train_rmse_m": rms(res[(0, "train")]), "val_rmse_m": rms(res[(0, "val")]),
                     "params": stages[0].x, "declared_effects": [e.name for e in declared]},
        "localization": localization,
        "rig": _rig(prep, stages),
        "effects": effects,
        "verdict": verdict.name,
        "residual_rmse_m": final,
        "verdict_reason": verdict.reason + "".join(
            f"; {e['name']} or {' or '.join(e['ambiguous_with'])} explain the validation data equally well"
            for e in effects if e["ambiguous_with"]),
        "ambiguous": [[e["name"]] + e["ambiguous_with"] for e in effects if e["ambiguous_with"]],
        "attainable_gap_closed_pct": 100.0 * (base - final) / attainable if attainable > 0 else 0.0,
        "remaining": {"rmse_m": final, "ratio_to_floor": final / fl, "localization": remaining_localization},
        "coverage": verdict.coverage,
        "candidates": [t.summary() for t in tried],
        "not_applicable": skipped,
        "split": {"how": how, "trials": {s: sorted(t for t, v in assignment.items() if v == s)
                                          for s in ("train", "val", "test")},
                  "samples": {s: int(len(v)) for s, v in fitter.rows.items()}},
        "model": {"kernel": kernel.name, "actuation": prep.ctx.actuation, "stations_m": list(kernel.stations)},
        "stages": [{"effects": st.names, "test_rmse_m": rms(res[(k, "test")]), "val_rmse_m": rms(res[(k, "val")]),
                    "train_rmse_m": rms(res[(k, "train")])} for k, st in enumerate(stages)],
        "timing": {"seconds": seconds, "model_evaluations": fitter.evaluations},
    }
    return _plain(data)


# ---------------------------------------------------------------------------------------------
# readable report


def text_report(d: dict) -> str:
    mm = lambda v: "n/a" if v is None else f"{v * 1e3:.3g} mm"  # noqa: E731
    b = d["baseline"]
    lines = [f"Sim-to-real diagnosis ({d['model']['kernel']}, {d['model']['actuation']} actuation)",
             "", f"Verdict: {d['verdict'].upper()} - {d['verdict_reason']}", "",
             f"Split: {d['split']['how']} ({d['split']['samples']})",
             f"Noise floor: {mm(b['noise_floor_m'])} (from {b['noise_floor_method']}, "
             f"{b['noise_floor_samples']} samples: "
             f"{b['noise_floor_how']})",
             f"Rig: tracker lag {d['rig']['delay_samples']:.2f} samples behind the commands "
             f"(fitted with the registration)",
             f"Nominal model (stiffness + registration"
             f"{', ' + ', '.join(b['declared_effects']) if b['declared_effects'] else ''}): "
             f"train {mm(b['train_rmse_m'])}, validation {mm(b['val_rmse_m'])}, test {mm(b['heldout_rmse_m'])} "
             f"= {b['gap_ratio']:.2f} x floor (lack of fit p = {b['lack_of_fit']['p_value']:.2g})", ""]
    lines.append("Effects accepted (gap on the untouched test trials):")
    if not d["effects"]:
        lines.append("  none")
    for e in d["effects"]:
        ps = ", ".join(f"{k} = {v:.4g} {e['units'].get(k, '') if e['units'].get(k, '') != '1' else ''}".rstrip()
                       for k, v in e["params"].items())
        lines.append(f"  + {e['name']} ({ps}): {mm(e['heldout_rmse_before_m'])} -> {mm(e['heldout_rmse_after_m'])} "
                     f"(shrink {e['shrink_pct']:.0f} %, {e['attainable_gap_closed_pct']:.0f} % of the attainable gap), "
                     f"{e['confidence']}")
        if e.get("ambiguous_with"):
            lines.append(f"    ambiguous with {', '.join(e['ambiguous_with'])} (within the bootstrap spread on "
                         f"validation); to separate them: {e['separating_experiment']}")
    lines.append(f"Remaining: {mm(d['residual_rmse_m'])} = {d['remaining']['ratio_to_floor']:.2f} x floor; "
                 f"{d['attainable_gap_closed_pct']:.0f} % of the attainable gap closed")
    loc = d["localization"]
    lines += ["", "Where the nominal model's held-out gap lies:"]
    for name, m in loc["by_marker"].items():
        lines.append(f"  marker {name} (s = {m['s_m'] * 1e3:.0f} mm): {mm(m['rmse_m'])}")
    bd = loc["by_direction"]
    lines.append("  by motion: " + ", ".join(f"{k} {mm(v['rmse_m'])}" for k, v in bd.items()
                                             if isinstance(v, dict) and "rmse_m" in v))
    if bd.get("matched_pairs"):
        lines.append(f"  loading vs unloading at {bd['matched_pairs']} matched commands: "
                     f"measured {mm(bd['hysteresis_measured_m'])}, "
                     f"model {mm(bd['hysteresis_model_m'])}")
        band = bd.get("band_vs_load") or {}
        if band.get("ratio") is not None:
            lines.append(f"  band vs load: {mm(band['low_load_m'])} below, {mm(band['high_load_m'])} above half the "
                         f"command range (x {band['ratio']:.2f}: constant = additive dead band, growing = capstan)")
    lines.append("  by mount: " + ", ".join(f"{k} {mm(v['rmse_m'])}" for k, v in loc["by_mount"].items()))
    lines.append("  by command: " + ", ".join(f"{b_['from']:.2f}-{b_['to']:.2f} {mm(b_['rmse_m'])}"
                                              for b_ in loc["by_command"]["bins"]))
    h = loc["over_time"]["holds"]
    if h.get("count"):
        lines.append(f"  holds: {h['count']}, measured drift {mm(h['drift_measured_m'])}, "
                     f"residual drift {mm(h['drift_residual_m'])}")
    lines.append(f"  rigid transform removes {100 * (loc['rigid_share'] or 0):.0f} % of the held-out MSE")
    for key, v in loc.get("parameter_drift", {}).items():
        if "max_relative_change" in v:
            lines.append(f"  stiffness refitted by {key}: {100 * v['max_relative_change']:.0f} % apart "
                         f"(z = {v['z']:.1f})"
                         f"{' <- drifts' if v['drifts'] else ''}")
    for w in d.get("warnings", []):
        lines.append(f"Warning: {w}")
    lines += ["", "Assumptions (where the description or the data are silent):"]
    lines += [f"  - {a['what']} ({a['why']}); if wrong: {a['changes']}" for a in d.get("assumptions", [])]
    cov = d["coverage"]
    lines += ["", f"Coverage: {cov['rating']}"]
    lines += [f"  - {p}" for p in cov["problems"]]
    if cov["not_excited"]:
        lines.append(f"  not excited by this protocol (cannot be ruled out): {', '.join(cov['not_excited'])}")
    lines += ["", "Candidates tried:"]
    for c in d["candidates"]:
        lines.append(f"  round {c['round']}: {c['name']}: {c['reason']}")
    for name, why in d["not_applicable"].items():
        lines.append(f"  {name}: not applicable ({why})")
    return "\n".join(lines) + "\n"


def plots(diag, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planner.fileio import atomic_savefig

    d, fitter, res = diag.data, diag.fitter, diag.residuals
    prep = diag.prep
    final_k = len(diag.stages) - 1
    rows = np.sort(np.concatenate([fitter.rows["val"], fitter.rows["test"]]))
    order = np.argsort(np.concatenate([fitter.rows["val"], fitter.rows["test"]]))
    r0 = np.concatenate([res[(0, "val")], res[(0, "test")]])[order]
    rf = np.concatenate([res[(final_k, "val")], res[(final_k, "test")]])[order]
    fl = d["baseline"]["noise_floor_m"]
    files = []
    markers = prep.ds.meta.markers
    # 1. residual vs arc length
    fig, ax = plt.subplots(figsize=(5, 3.5))
    s = [m.s * 1e3 for m in markers]
    ax.plot(s, [np.sqrt(np.nanmean(np.sum(r0[:, j] ** 2, -1))) * 1e3 for j in range(len(markers))], "o-",
            label="nominal")
    ax.plot(s, [np.sqrt(np.nanmean(np.sum(rf[:, j] ** 2, -1))) * 1e3 for j in range(len(markers))], "s-",
            label="with effects")
    ax.axhline(fl * 1e3, color="k", ls=":", label="noise floor")
    ax.set_xlabel("marker arc length s (mm)")
    ax.set_ylabel("held-out RMSE (mm)")
    ax.legend(fontsize=8)
    ax.set_title("residual along the body", fontsize=9)
    fig.tight_layout()
    files.append(atomic_savefig(fig, out / "residual_vs_arclength.png", dpi=90).name)
    plt.close(fig)
    # 2. by direction
    fig, ax = plt.subplots(figsize=(5, 3.5))
    kinds = ["loading", "unloading", "hold"]
    mv = prep.moving[rows]
    x = np.arange(len(kinds))
    for off, r, lab in ((-0.2, r0, "nominal"), (0.2, rf, "with effects")):
        vals = [np.sqrt(np.nanmean(np.sum(r[mv == k] ** 2, -1))) * 1e3 if np.any(mv == k) else 0 for k in kinds]
        ax.bar(x + off, vals, 0.4, label=lab)
    ax.axhline(fl * 1e3, color="k", ls=":", label="noise floor")
    ax.set_xticks(x, kinds)
    ax.set_ylabel("held-out RMSE (mm)")
    ax.legend(fontsize=8)
    ax.set_title("by motion direction (from the commands)", fontsize=9)
    fig.tight_layout()
    files.append(atomic_savefig(fig, out / "by_direction.png", dpi=90).name)
    plt.close(fig)
    # 3. workspace map of the most distal marker
    j = int(np.argmax([m.s for m in markers]))
    meas = fitter.meas[rows][:, j]
    ok = np.all(np.isfinite(meas), axis=1)
    c = meas[ok] - meas[ok].mean(axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    uv = c @ Vt[:2].T * 1e3
    fig, axs = plt.subplots(1, 2, figsize=(9, 4))
    e0 = np.sqrt(np.sum(r0[ok, j] ** 2, -1)) * 1e3
    ef = np.sqrt(np.sum(rf[ok, j] ** 2, -1)) * 1e3
    vmax = float(np.nanpercentile(e0, 98)) if e0.size else 1.0
    for ax, e, title in ((axs[0], e0, "nominal"), (axs[1], ef, "with effects")):
        sc = ax.scatter(uv[:, 0], uv[:, 1], c=e, s=8, cmap="viridis", vmin=0, vmax=vmax)
        ax.set_title(f"{title}: |error| of marker {markers[j].name}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("principal axis 1 (mm)")
    axs[0].set_ylabel("principal axis 2 (mm)")
    fig.colorbar(sc, ax=axs, label="mm", shrink=0.8)
    files.append(atomic_savefig(fig, out / "workspace_map.png", dpi=90).name)
    plt.close(fig)
    # 4. before / after
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = ["nominal"] + ["+" + e["name"] for e in d["effects"]]
    vals = [d["baseline"]["heldout_rmse_m"] * 1e3] + [e["heldout_rmse_after_m"] * 1e3 for e in d["effects"]]
    ax.bar(range(len(vals)), vals, color=["tab:gray"] + ["tab:green"] * (len(vals) - 1))
    ax.axhline(fl * 1e3, color="k", ls=":", label="noise floor")
    ax.axhline(EXPLAINED_RATIO * fl * 1e3, color="k", ls="--", lw=0.7, label=f"{EXPLAINED_RATIO} x floor")
    ax.set_xticks(range(len(vals)), labels, fontsize=8)
    ax.set_ylabel("test RMSE (mm)")
    ax.set_title(f"before / after (verdict: {d['verdict']})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(atomic_savefig(fig, out / "before_after.png", dpi=90).name)
    plt.close(fig)
    return files


def write_report(diag, out: str | Path) -> dict:
    """diagnosis.json, report.txt, report.html (a self-contained page, planner/diagnosis/html.py)
    and the PNG plots into directory ``out``."""
    from planner.fileio import atomic_write_json, atomic_write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = text_report(diag.data)
    files = plots(diag, out)
    atomic_write_json(out / "diagnosis.json", diag.data)
    atomic_write_text(out / "report.txt", text)
    from planner.diagnosis.html import render

    page = render(diag.data, {f: (out / f).read_bytes() for f in files})
    atomic_write_text(out / "report.html", page)
    return {"dir": str(out), "files": ["diagnosis.json", "report.txt", "report.html", *files]}
