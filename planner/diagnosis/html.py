"""``report.html``: the diagnosis as a page people read in a browser.

One self-contained file (figures embedded as base64 PNG, inline CSS, no script, no external
resource: it opens offline and can be mailed), in reading order: the verdict and the before/after
gap, what the accepted effects changed, where the nominal model's gap lies (tables and captioned
figures), every candidate tried (screened, refitted, accepted, why), the assumptions and what the
protocol covered, the split, the model's stages, and links to ``diagnosis.json`` /
``report.txt``. Built from the ``crp-diagnosis/1`` object only, so a stored diagnosis.json
renders the same page (:func:`render`).
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any, Iterable

VERDICT_STYLE = {"explained": ("#1b7f3b", "explained"), "no-gap": ("#1f5fa8", "no gap"),
                 "partly-explained": ("#b06a00", "partly explained")}

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;color:#1d232a;max-width:64rem;margin:0 auto;
padding:1.5rem;line-height:1.45}
h1{font-size:1.6rem;margin:.2rem 0}h2{font-size:1.2rem;border-bottom:1px solid #d8dde3;padding-bottom:.2rem;margin-top:2rem}
h3{font-size:1rem;margin:1.2rem 0 .4rem}
.sub{color:#5b6670;margin:0 0 1rem}
.verdict{border-radius:.5rem;padding:1rem 1.2rem;color:#fff;margin:1rem 0}
.verdict b{font-size:1.3rem;text-transform:uppercase;letter-spacing:.04em}
.verdict p{margin:.4rem 0 0}
.kpis{display:grid;grid-template-columns:repeat(auto-fit,minmax(11rem,1fr));gap:.6rem;margin:1rem 0}
.kpi{background:#f3f5f7;border-radius:.4rem;padding:.6rem .8rem}
.kpi .v{font-size:1.35rem;font-weight:600}.kpi .l{font-size:.8rem;color:#5b6670}
table{border-collapse:collapse;width:100%;margin:.4rem 0 1rem;font-size:.9rem}
th,td{border-bottom:1px solid #e2e6ea;padding:.3rem .5rem;text-align:left;vertical-align:top}
th{background:#f3f5f7;font-weight:600}td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr.yes td{background:#eef8f1}
figure{margin:1rem 0;text-align:center}figure img{max-width:100%;height:auto;border:1px solid #e2e6ea}
figcaption{font-size:.85rem;color:#5b6670;margin-top:.3rem;text-align:left}
.grid2{display:grid;grid-template-columns:repeat(auto-fit,minmax(22rem,1fr));gap:1rem}
.warn{background:#fff4e0;border-left:4px solid #b06a00;padding:.4rem .8rem;margin:.5rem 0}
nav a{margin-right:1rem}details{margin:.4rem 0}code{background:#f3f5f7;padding:0 .2rem;border-radius:.2rem}
footer{margin-top:2rem;font-size:.8rem;color:#5b6670}
"""  # noqa: E501

CAPTIONS = {
    "before_after.png": "Held-out (test-trial) RMSE of the nominal model and after each accepted effect, against the "
                        "noise floor (dotted) and the 'explained' threshold (dashed).",
    "residual_vs_arclength.png": "Held-out RMSE per marker along the body (arc length s), nominal and with the "
                                 "accepted effects: a gap growing towards the tip points at distributed effects.",
    "by_direction.png": "Held-out RMSE by motion direction, read from the command history: a loading/unloading "
                        "difference is the signature of friction hysteresis or play.",
    "workspace_map.png": "Error of the most distal marker over the workspace (the two principal axes of its "
                         "measured positions), nominal and with the effects.",
}


def _e(v: Any) -> str:
    return html.escape(str(v), quote=True)


def mm(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return "0 mm" if abs(v) < 1e-9 else f"{v * 1e3:.{digits}g} mm"     # below a nanometre is rounding


def _num(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return format(v, fmt) if isinstance(v, float) else str(v)
    return _e(v)


def table(headers: Iterable[str], rows: Iterable[Iterable[Any]], numeric: Iterable[int] = (),
          row_class: Iterable[str] | None = None) -> str:
    """An HTML table; cells are escaped text unless given as ``("html", markup)``."""
    numeric = set(numeric)
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = []
    classes = list(row_class) if row_class is not None else None
    for i, row in enumerate(rows):
        cells = []
        for j, c in enumerate(row):
            text = c[1] if isinstance(c, tuple) and c and c[0] == "html" else _e(c)
            cells.append(f"<td class='n'>{text}</td>" if j in numeric else f"<td>{text}</td>")
        cls = f" class='{classes[i]}'" if classes and classes[i] else ""
        body.append(f"<tr{cls}>{''.join(cells)}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def figure(png: bytes, name: str, caption: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f"<figure id='fig-{_e(Path(name).stem)}'><img src='data:image/png;base64,{data}' alt='{_e(caption)}'>"
            f"<figcaption><b>{_e(Path(name).stem.replace('_', ' ').capitalize())}.</b> {_e(caption)}"
            f"</figcaption></figure>")


def _params(params: dict, units: dict | None = None, std: dict | None = None) -> str:
    out = []
    for k, v in (params or {}).items():
        unit = (units or {}).get(k, "")
        unit = "" if unit in ("", "1") else f" {unit}"
        s = (std or {}).get(k)
        spread = f" &plusmn; {s:.2g}" if isinstance(s, (int, float)) and s is not None and math.isfinite(s) else ""
        value = f"{v:.4g}" if isinstance(v, (int, float)) else _e(v)
        out.append(f"<code>{_e(k)}</code> = {value}{spread}{_e(unit)}")
    return ", ".join(out) or "&ndash;"


def _verdict(d: dict) -> str:
    colour, label = VERDICT_STYLE.get(d.get("verdict"), ("#5b6670", d.get("verdict", "?")))
    b = d["baseline"]
    kpis = [("held-out RMSE, nominal model", mm(b["heldout_rmse_m"])),
            ("held-out RMSE, with the accepted effects", mm(d["residual_rmse_m"])),
            ("noise floor", mm(b["noise_floor_m"])),
            ("nominal gap / noise floor", f"{b['gap_ratio']:.2f} x"),
            ("remaining / noise floor", f"{d['remaining']['ratio_to_floor']:.2f} x"),
            ("attainable gap closed", f"{d['attainable_gap_closed_pct']:.0f} %")]
    tiles = "".join(f"<div class='kpi'><div class='v'>{_e(v)}</div><div class='l'>{_e(k)}</div></div>" for k, v in kpis)
    return (f"<section id='verdict'><div class='verdict' style='background:{colour}'><b>{_e(label)}</b>"
            f"<p>{_e(d['verdict_reason'])}</p></div><div class='kpis'>{tiles}</div></section>")


def _effects(d: dict) -> str:
    rows, classes = [], []
    for e in d["effects"]:
        rows.append([e["name"], ("html", _params(e["params"], e.get("units"), e.get("param_std"))),
                     f"{mm(e['heldout_rmse_before_m'])} → {mm(e['heldout_rmse_after_m'])}", f"{e['shrink_pct']:.0f} %",
                     f"{e['attainable_gap_closed_pct']:.0f} %", e["confidence"], e.get("summary", "")])
        classes.append("yes")
    if not rows:
        return "<h2 id='effects'>Effects accepted</h2><p>None: no candidate effect passed on the validation trials.</p>"
    return ("<h2 id='effects'>Effects accepted</h2><p>Measured on the untouched test trials (the fit used the "
            "training trials, the selection the validation trials).</p>"
            + table(["effect", "fitted parameters (± 1 sigma)", "test RMSE before → after", "shrink",
                     "of the attainable gap", "confidence", "what it is"], rows, numeric=(3, 4), row_class=classes))


def _loc_tables(loc: dict, title: str) -> str:
    parts = [f"<h3>{_e(title)}</h3>"]
    parts.append(table(["marker", "arc length s", "RMSE", "samples"],
                       [[k, f"{v['s_m'] * 1e3:.0f} mm", mm(v["rmse_m"]), v["n"]] for k, v in loc["by_marker"].items()],
                       numeric=(1, 2, 3)))
    bd = loc["by_direction"]
    rows = [[k, mm(v["rmse_m"]), v["n"]] for k, v in bd.items() if isinstance(v, dict) and "rmse_m" in v]
    parts.append("<div class='grid2'><div>"
                 + table(["motion (from the commands)", "RMSE", "samples"], rows, numeric=(1, 2)))
    if bd.get("matched_pairs"):
        parts.append(f"<p>Loading vs unloading at {bd['matched_pairs']} matched commands: measured "
                     f"{_e(mm(bd.get('hysteresis_measured_m')))} apart, the model "
                     f"{_e(mm(bd.get('hysteresis_model_m')))}.</p>")
    parts.append("</div><div>" + table(["mount", "RMSE", "samples"],
                                       [[k, mm(v["rmse_m"]), v["n"]] for k, v in loc["by_mount"].items()],
                                       numeric=(1, 2)) + "</div></div>")
    cmd = loc.get("by_command", {}).get("bins", [])
    if cmd:
        parts.append(table([f"command magnitude ({loc['by_command'].get('unit', '')})", "RMSE", "samples"],
                           [[f"{b['from']:.2f} – {b['to']:.2f}", mm(b["rmse_m"]), b["n"]] for b in cmd],
                           numeric=(1, 2)))
    ot = loc.get("over_time", {})
    if ot.get("bins"):
        rows = [[f"{b['t0_s']:.0f} – {b['t1_s']:.0f} s", mm(b["rmse_m"]), b["n"]] for b in ot["bins"]]
        within = ot.get("within_trial", {})
        rows += [[f"within each trial: {k.replace('_', ' ')}", mm(v["rmse_m"]), v["n"]] for k, v in within.items()]
        parts.append(table(["over time", "RMSE", "samples"], rows, numeric=(1, 2)))
        holds = ot.get("holds", {})
        if holds.get("count"):
            parts.append(f"<p>{holds['count']} holds: measured drift {_e(mm(holds.get('drift_measured_m')))}, "
                         f"residual drift {_e(mm(holds.get('drift_residual_m')))}.</p>")
    if loc.get("rigid_share") is not None:
        parts.append(f"<p>A rigid transform of the predictions removes {100 * loc['rigid_share']:.0f} % of the "
                     "held-out mean squared error (a registration or base-pose problem shows as a large share).</p>")
    drift = [(k, v) for k, v in loc.get("parameter_drift", {}).items() if "max_relative_change" in v]
    if drift:
        parts.append(table(["stiffness refitted by", "largest relative change", "z", "drifts"],
                           [[k, f"{100 * v['max_relative_change']:.0f} %", f"{v['z']:.1f}", _num(bool(v["drifts"]))]
                            for k, v in drift],
                           numeric=(1, 2)))
    return "".join(parts)


def _candidates(d: dict) -> str:
    rows, classes = [], []
    for c in d["candidates"]:
        refit = (f"{mm(c['val_rmse_before_m'])} → {mm(c['val_rmse_after_m'])}" if "val_rmse_after_m" in c
                 else "not refitted")
        gain = c.get("screen_gain_m2")
        rows.append([c["round"], c["name"], "n/a" if gain is None else f"{gain * 1e6:.3g} mm²", refit,
                     _num(c.get("consistency"), ".2f"), _num(c.get("identifiable")), "yes" if c["accepted"] else "no",
                     c["reason"]])
        classes.append("yes" if c["accepted"] else "")
    out = ("<h2 id='candidates'>Candidates tried</h2><p>Each round screens every candidate effect by the linearised "
           "training-residual reduction, refits the promising ones and keeps at most one, judged on the validation "
           "trials.</p>" + table(["round", "effect", "screened: residual reduction", "refitted: validation RMSE",
                                  "consistency", "identifiable", "accepted", "why"], rows, numeric=(0, 2, 4),
                                 row_class=classes))
    if d.get("not_applicable"):
        out += table(["not applicable", "why"], [[k, v] for k, v in d["not_applicable"].items()])
    return out


def _assumptions(d: dict) -> str:
    b, cov = d["baseline"], d["coverage"]
    lof = b["lack_of_fit"]
    rows = [["noise floor",
             f"{mm(b['noise_floor_m'])} from {b['noise_floor_method']} ({b['noise_floor_samples']} samples)"],
            ["lack-of-fit test", f"test MSE / noise variance = {lof.get('ratio', float('nan')):.3g}, p = "
                                 f"{lof.get('p_value', float('nan')):.2g} "
                                 f"({'significant' if lof.get('significant') else 'not significant'})"],
            ["nominal model", f"{d['model']['kernel']} with stiffness and registration fitted"
                              + (f", declared effects: {', '.join(b['declared_effects'])}"
                                 if b["declared_effects"] else "")],
            ["nominal fit",
             f"train {mm(b['train_rmse_m'])}, validation {mm(b['val_rmse_m'])}, test {mm(b['heldout_rmse_m'])}"]]
    rows += [[a["what"], f"{a['why']}; if wrong: {a['changes']}"] for a in d.get("assumptions", [])]
    out = "<h2 id='assumptions'>Assumptions and coverage</h2>" + table(["", ""], rows)
    out += "".join(f"<div class='warn'>{_e(w)}</div>" for w in d.get("warnings", []))
    out += f"<h3>Coverage: {_e(cov['rating'])}</h3>"
    out += "".join(f"<div class='warn'>{_e(p)}</div>" for p in cov.get("problems", []))
    if cov.get("not_excited"):
        out += (f"<p>Not excited by this protocol (cannot be ruled out): {_e(', '.join(cov['not_excited']))}.</p>")
    eff = cov.get("effects", {})
    if eff:
        out += table(["effect", "excitation", "what in the data excites it"],
                     [[k, "n/a" if v.get("excitation") is None else f"{v['excitation']:.2f}", v.get("note", "")]
                      for k, v in eff.items()], numeric=(1,))
    proto = cov.get("protocol", {})
    if proto:
        out += "<details><summary>Protocol figures</summary>" + table(
            ["", ""], [[k.replace("_", " "), _num(v)] for k, v in proto.items()]) + "</details>"
    return out


def _split(d: dict) -> str:
    sp = d["split"]
    rows = [[s, sp["samples"].get(s, 0), len(sp["trials"].get(s, []))] for s in ("train", "val", "test")]
    out = (f"<h2 id='split'>Split</h2><p>{_e(sp['how'])}. Whole trials only: no run is shared between the fit "
           "and the evaluation.</p>" + table(["split", "samples", "trials"], rows, numeric=(1, 2)))
    for s in ("train", "val", "test"):
        trials = sp["trials"].get(s, [])
        out += f"<details><summary>{_e(s)} trials ({len(trials)})</summary><p>{_e(', '.join(trials))}</p></details>"
    return out


def _stages(d: dict) -> str:
    rows = [[", ".join(st["effects"]) or "nominal", mm(st["train_rmse_m"]), mm(st["val_rmse_m"]), mm(st["test_rmse_m"])]
            for st in d.get("stages", [])]
    t = d.get("timing", {})
    return ("<h2 id='model'>Model stages</h2>" + table(["effects", "train RMSE", "validation RMSE", "test RMSE"], rows,
                                                      numeric=(1, 2, 3))
            + f"<p>Kernel {_e(d['model']['kernel'])}, {_e(d['model']['actuation'])} actuation; "
              f"{_num(t.get('seconds'), '.1f')} s, {_num(t.get('model_evaluations'))} model evaluations.</p>")


def render(d: dict, images: dict[str, bytes] | None = None, json_name: str = "diagnosis.json",
           text_name: str = "report.txt") -> str:
    """The page for diagnosis ``d`` (a ``crp-diagnosis/1`` dict); ``images``: PNG bytes by file name
    (the names of :func:`planner.diagnosis.report.plots`), embedded where they belong."""
    images = dict(images or {})

    def fig(name: str) -> str:
        png = images.pop(name, None)
        return figure(png, name, CAPTIONS.get(name, "")) if png else ""

    title = f"Sim-to-real diagnosis: {d['model']['kernel']}, {d['model']['actuation']} actuation"
    nav = "".join(f"<a href='#{a}'>{_e(t)}</a>" for a, t in (("effects", "effects"), ("localization", "where"),
                                                               ("candidates", "candidates"),
                                                               ("assumptions", "assumptions"),
                                                               ("split", "split"), ("files", "files")))
    body = [f"<h1>{_e(title)}</h1><p class='sub'>{_e(d.get('format', ''))} &middot; <a href='{_e(json_name)}'>"
            f"{_e(json_name)}</a> &middot; <a href='{_e(text_name)}'>{_e(text_name)}</a></p><nav>{nav}</nav>",
            _verdict(d), fig("before_after.png"), _effects(d),
            "<h2 id='localization'>Where the gap lies</h2>",
            _loc_tables(d["localization"], "Nominal model, held-out trials"),
            "<div class='grid2'>" + fig("residual_vs_arclength.png") + fig("by_direction.png") + "</div>",
            fig("workspace_map.png")]
    remaining = d.get("remaining", {}).get("localization")
    if remaining:
        body.append(_loc_tables(remaining, "After the accepted effects"))
    body += [_candidates(d), _assumptions(d), _split(d), _stages(d)]
    for name in sorted(images):                      # any further figure, uncaptioned
        body.append(fig(name))
    body.append(f"<h2 id='files'>Files</h2><ul><li><a href='{_e(json_name)}'>{_e(json_name)}</a>: the machine-readable "
                f"diagnosis (crp-diagnosis/1)</li><li><a href='{_e(text_name)}'>{_e(text_name)}</a>: the same "
                "report as text</li></ul><footer>Written by crp diagnose; this page is self-contained (figures "
                "embedded) and opens offline.</footer>")
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{_e(title)}</title><style>{CSS}</style></head><body>{''.join(body)}</body></html>\n")
