"""Sim-to-real diagnosis on small synthetic recordings whose effect is withheld (the generator,
planner/validation/diagnosis_generator.py, is a discrete-disk robot with its own effect
formulations), and the ``crp diagnose`` command. The full statistics run is in test_diagnosis_stats.py (slow)."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest

from conftest import crp_command
from planner.datasets import read_dataset
from planner.datasets.format import DatasetError
from planner.diagnosis import diagnose, write_report
from planner.errors import RequestError
from planner.validation import diagnosis_generator as G

KEYS = {"format", "baseline", "localization", "effects", "verdict", "residual_rmse_m"}
LOC_KEYS = {"by_marker", "by_direction", "by_mount", "over_time", "rigid_share"}
EFFECT_KEYS = {"name", "params", "heldout_rmse_before_m", "heldout_rmse_after_m", "shrink_pct"}


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("diag")
    out = {}
    for case in (G.Case("none", (), seed=5, steps=3), G.Case("backlash", ("backlash",), seed=7, steps=3),
                 G.Case("poor", (), seed=9, protocol="poor", steps=4)):
        out[case.name] = (G.simulate(case, root / case.name), case)
    return out


@pytest.fixture(scope="module")
def results(cases):
    return {name: diagnose(path) for name, (path, _) in cases.items()}


def test_generator_writes_a_valid_rich_dataset(cases):
    path, case = cases["none"]
    ds = read_dataset(path)
    assert len(ds) == case.info["samples"] and len(ds.meta.mounts) == 2
    patterns = {t.pattern for t in ds.meta.trials}
    assert {"ramp", "pair", "circle", "hold", "all-same"} <= patterns
    assert any(t.id.endswith("rep2") for t in ds.meta.trials)                 # replicates
    assert all(t.split is None for t in ds.meta.trials)                        # no hint of the effect
    assert "effect" not in (path / "meta.toml").read_text()


def test_no_effect_case_is_no_gap(results, cases):
    d = results["none"].data
    assert d["verdict"] == "no-gap" and d["effects"] == []
    # the noise floor from the holds is the generator's marker noise (sqrt(3) sigma)
    true = cases["none"][1].info["noise_floor_m"]
    assert d["baseline"]["noise_floor_m"] == pytest.approx(true, rel=0.15)
    assert d["baseline"]["noise_floor_method"] == "holds"


def test_hidden_backlash_is_named_and_closes_the_gap(results):
    d = results["backlash"].data
    assert [e["name"] for e in d["effects"]] == ["backlash"]
    assert d["verdict"] == "explained"
    e = d["effects"][0]
    assert e["heldout_rmse_after_m"] <= 1.5 * d["baseline"]["noise_floor_m"]
    assert e["shrink_pct"] > 50
    assert 3e-4 < e["params"]["width"] < 7e-4                  # the generator's dead band: 0.35-0.6 mm
    # the gap lay in the unloading branch at matched commands
    bd = d["localization"]["by_direction"]
    # (the nominal's fitted tracker lag mimics part of it on ramps: a lag shifts the branches too)
    assert bd["matched_pairs"] > 10 and bd["hysteresis_measured_m"] > bd["hysteresis_model_m"] + 5e-4


def test_output_shape_is_crp_diagnosis_1(results):
    d = results["backlash"].data
    assert KEYS <= set(d) and d["format"] == "crp-diagnosis/1"
    assert {"heldout_rmse_m", "noise_floor_m"} <= set(d["baseline"])
    assert LOC_KEYS <= set(d["localization"])
    assert d["verdict"] in ("no-gap", "explained", "partly-explained")
    for e in d["effects"]:
        assert EFFECT_KEYS <= set(e)
    json.dumps(d, allow_nan=False)


def test_split_is_by_whole_trials(results):
    d = results["backlash"].data
    trials = d["split"]["trials"]
    sets = [set(trials[s]) for s in ("train", "val", "test")]
    assert all(sets) and not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    fitter = results["backlash"].fitter
    tri = fitter.prep.trial_index
    for a in ("train", "val", "test"):
        for b in ("train", "val", "test"):
            if a < b:
                assert not set(tri[fitter.rows[a]]) & set(tri[fitter.rows[b]])


def test_poor_protocol_is_poor_coverage_not_no_gap(results):
    d = results["poor"].data
    assert d["coverage"]["rating"] == "poor"
    assert d["verdict"] != "no-gap"
    assert "cannot be ruled out" in d["verdict_reason"]
    assert d["coverage"]["protocol"]["matched_pairs"] == 0


def test_report_files(results, tmp_path):
    written = write_report(results["backlash"], tmp_path / "rep")
    for name in ("diagnosis.json", "report.txt", "report.html", "residual_vs_arclength.png", "by_direction.png",
                 "workspace_map.png", "before_after.png"):
        assert (tmp_path / "rep" / name).is_file() and name in written["files"]
    text = (tmp_path / "rep" / "report.txt").read_text()
    assert "backlash" in text and "Verdict: EXPLAINED" in text


@pytest.fixture(scope="module")
def html_report(results, tmp_path_factory):
    out = tmp_path_factory.mktemp("html")
    write_report(results["backlash"], out)
    return out / "report.html", results["backlash"].data


def test_html_report_is_a_self_contained_page(html_report):
    import re

    path, d = html_report
    page = path.read_text()
    assert page.startswith("<!doctype html>") and "<pre>" not in page
    # verdict and before/after gap first, before any other section
    verdict_at = page.index("id='verdict'")
    assert verdict_at < page.index("id='effects'") < page.index("id='localization'") < page.index("id='candidates'")
    assert "EXPLAINED".lower() in page[verdict_at:verdict_at + 400].lower()
    assert f"{d['baseline']['heldout_rmse_m'] * 1e3:.3g} mm" in page and f"{d['residual_rmse_m'] * 1e3:.3g} mm" in page
    # every figure embedded, with a caption; nothing loaded from elsewhere
    assert page.count("src='data:image/png;base64,") == 4 and page.count("<figcaption>") == 4
    assert not re.search(r"(src|href)=['\"](https?:|//)", page) and "<script" not in page
    # the candidate table: every candidate, screened / refitted / accepted / why
    import html as html_lib

    for c in d["candidates"]:
        assert html_lib.escape(c["reason"], quote=True) in page
    assert "screened: residual reduction" in page and "refitted: validation RMSE" in page
    for section in ("assumptions", "split", "files"):
        assert f"id='{section}'" in page
    assert "href='diagnosis.json'" in page and "href='report.txt'" in page
    assert d["split"]["how"] in page and d["coverage"]["rating"] in page


def _chromium() -> str | None:
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


PROBE = """<script>addEventListener('load', () => {
  const imgs = [...document.images];
  const wide = [...document.querySelectorAll('table, figure img')].filter(e => e.getBoundingClientRect().right > innerWidth + 1);
  document.title = 'PROBE' + JSON.stringify({images: imgs.length, decoded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
    height: document.documentElement.scrollHeight, overflow: wide.length,
    scrollWidth: document.documentElement.scrollWidth, width: innerWidth, tables: document.querySelectorAll('table').length});
});</script>"""  # noqa: E501


def test_html_report_lays_out_in_headless_chromium(html_report, tmp_path):
    """Rendered by a real browser (skipped where none is installed: `apt-get install chromium`)."""
    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium/Chrome on this machine (apt-get install chromium to run this check)")
    from PIL import Image

    path, d = html_report
    base = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,2400", "--enable-logging=stderr", "--v=0"]
    shot = tmp_path / "shot.png"
    proc = subprocess.run(base + [f"--screenshot={shot}", path.as_uri()], capture_output=True, text=True, timeout=120)
    assert shot.is_file(), proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not console, console
    with Image.open(shot) as img:
        assert img.size == (1280, 2400)
        rgb = np.asarray(img.convert("RGB")).astype(int)
    green = np.all(np.abs(rgb[:400] - np.array([0x1B, 0x7F, 0x3B])) < 12, axis=-1).sum()
    assert green > 20000                                   # the verdict banner sits at the top
    colours = np.unique(rgb.reshape(-1, 3) @ np.array([65536, 256, 1])).size
    assert colours > 200                                   # text, tables and the plots drew
    # the layout itself, measured by the browser on a copy with a probe script
    probe = tmp_path / "probe.html"
    probe.write_text(path.read_text().replace("</body>", PROBE + "</body>"))
    dom = subprocess.run(base + ["--dump-dom", "--virtual-time-budget=5000", probe.as_uri()], capture_output=True,
                         text=True, timeout=120)
    title = dom.stdout.split("<title>PROBE", 1)[1].split("</title>", 1)[0]
    m = json.loads(title.replace("&quot;", '"'))
    assert m["images"] == 4 and m["decoded"] == 4             # every embedded figure decodes
    assert m["overflow"] == 0 and m["scrollWidth"] <= m["width"]   # nothing sticks out sideways
    assert m["tables"] >= 8 and m["height"] > 2400            # a long page, not a blank one


def test_declared_effect_joins_the_nominal_model(cases):
    path, _ = cases["backlash"]
    d = diagnose(path, with_effects=["backlash"]).data
    assert d["baseline"]["declared_effects"] == ["backlash"]
    assert all(e["name"] != "backlash" for e in d["effects"])
    assert d["verdict"] == "no-gap"


def test_errors_are_one_line(cases, tmp_path):
    path, _ = cases["none"]
    with pytest.raises(RequestError, match="--with tendon_elastic: unknown effect"):
        diagnose(path, with_effects=["tendon_elastic"])
    with pytest.raises(RequestError, match="hyperelastic does not apply under displacement"):
        diagnose(path, with_effects=["hyperelastic"])
    with pytest.raises(DatasetError, match="no such dataset directory"):
        diagnose(tmp_path / "missing")


def test_cli_json(cases, tmp_path):
    path, _ = cases["none"]
    out = subprocess.run(crp_command() + ["diagnose", "--data", str(path), "--json", "--report", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert KEYS <= set(d) and d["verdict"] == "no-gap"
    assert (tmp_path / "r" / "report.html").is_file()
    bad = subprocess.run(crp_command() + ["diagnose", "--data", str(path), "--with", "friction", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert json.loads(bad.stdout)["error"]["code"] == "invalid_request"


def test_generator_effects_differ_from_the_library(tmp_path):
    """The generator's backlash is not the library's play operator (rounded engagement, per-drive
    widths): the library's sharp play cannot reproduce it exactly."""
    from robots.effects import play

    x = np.r_[np.linspace(0, 0.004, 41), np.linspace(0.004, 0, 41)[1:]][:, None]
    gen = G._smooth_backlash(x, np.array([5e-4]))
    lib = play(x - 5e-4, x + 5e-4, np.array([0]), np.zeros(1))
    assert np.max(np.abs(gen - lib)) > 1e-4
    # ... but both are dead bands of about the same size far from a reversal
    assert abs(gen[40, 0] - lib[40, 0]) < 5e-5
    assert math.isclose(float(np.max(x - gen)), 5e-4, rel_tol=0.1)


def test_tension_control_recorded_by_the_cosserat_model(tmp_path):
    """A tension-driven robot whose 'recording' comes from the Cosserat rod (gravity of the
    description, marker noise): the pcc kernel in its soft-spring tension limit names gravity."""
    from planner.datasets.format import Dataset, Marker, Meta, Trial, write_dataset
    from robots.description import load_robot
    from robots.models import get_model

    robot = load_robot("seed001-tdcr")
    rod = get_model("cosserat", robot, actuation="tension")
    rng = np.random.default_rng(0)
    U, Y, T, tr, trials = [], [], [], [], []
    t = 0.0
    for k in range(12):
        i, amp = k % 4, 1.5 + 0.5 * (k // 4)
        for a in np.r_[np.linspace(0, 1, 6)[1:], [1, 1, 1], np.linspace(1, 0, 6)[1:-1]]:
            u = np.full(4, 0.2)
            u[i] += amp * a
            u[(i + 1) % 4] += 0.5 * amp * a * (k % 2)
            U.append(u)
            Y.append(rod.forward(u).tip_position + rng.normal(0, 1e-4, 3))
            T.append(t)
            tr.append(f"t{k}")
            t += 0.5
        trials.append(Trial(f"t{k}", pattern="ramp"))
    meta = Meta(robot="seed001-tdcr", actuation="tension", markers=(Marker("tip", robot.length),), trials=tuple(trials))
    write_dataset(Dataset(meta, np.arange(len(U)), np.array(tr, dtype=object), np.array(T), np.array(U),
                          {"tip": np.array(Y)}), tmp_path / "rec")
    d = diagnose(tmp_path / "rec").data
    assert d["model"]["actuation"] == "tension"
    assert [e["name"] for e in d["effects"]] == ["gravity"]
    # the weight scale also absorbs what two arcs miss of a sagging rod: about the described weight
    assert 0.7 < d["effects"][0]["params"]["weight_scale"] < 2.5
    assert d["residual_rmse_m"] <= 1.5 * d["baseline"]["noise_floor_m"]
    assert "tendon_elasticity" in d["not_applicable"] and "backlash" not in d["not_applicable"]


@pytest.mark.slow
def test_any_model_through_the_generic_kernel(tmp_path):
    """--model cosserat: the Cosserat rod on its own recording, through its batched marker_frames
    (planner.fitting.kernels.MarkerKernel: exact derivatives; slow, the batched functions are built
    and the residual compiled once): the gravity it was given is found."""
    from planner.datasets.format import Dataset, Marker, Meta, Trial, write_dataset
    from robots.description import load_robot
    from robots.models import get_model

    robot = load_robot("seed001-tdcr")
    rod = get_model("cosserat", robot, actuation="tension")
    rng = np.random.default_rng(0)
    U, Y, T, tr, trials = [], [], [], [], []
    for k in range(6):
        for a in (0.3, 0.7, 1.0, 1.0, 1.0, 0.5):
            u = np.full(4, 0.2)
            u[k % 4] += 2.0 * a
            U.append(u)
            Y.append(rod.forward(u).tip_position + rng.normal(0, 1e-4, 3))
            T.append(0.5 * len(T))
            tr.append(f"t{k}")
        trials.append(Trial(f"t{k}", pattern="ramp"))
    meta = Meta(robot="seed001-tdcr", actuation="tension", markers=(Marker("tip", robot.length),), trials=tuple(trials))
    write_dataset(Dataset(meta, np.arange(len(U)), np.array(tr, dtype=object), np.array(T), np.array(U),
                          {"tip": np.array(Y)}), tmp_path / "rec")
    d = diagnose(tmp_path / "rec", model="cosserat").data
    assert d["model"]["kernel"] == "cosserat"
    assert [e["name"] for e in d["effects"]] == ["gravity"] and d["verdict"] == "explained"
