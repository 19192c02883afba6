"""Robot descriptions: every built-in loads; bad files fail naming the file and the key."""

import math

import pytest

from robots.description import builtin_names, load_robot
from robots.errors import DescriptionError

REQUIRED = ["seed000-hose", "seed001-tdcr", "seed002-sshape-i", "seed002-sshape-ii", "seed002-sshape-iii",
            "seed003-stiff-flop", "seed004-tdqcr", "opencr-ftdcr-v4", "opencr-ftdcr-v6",
            "sorosim-steel-rod", "sorosim-tpu-rod"]

GOOD = """
name = "t"
kind = "tendon-rod"
[backbone]
length = 0.2
outer_radius = 0.0005
youngs_modulus = 200e9
density = 7800
[[tendons]]
offset = 0.005
angle = 0.0
end = 0.2
max_tension = 10.0
"""


def write(tmp_path, text):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", REQUIRED)
def test_every_builtin_loads(name):
    robot = load_robot(name)
    assert robot.name == name
    assert name in builtin_names()


def test_seed001_matches_paper():
    r = load_robot("seed001-tdcr")
    assert r.n_tendons == 4 and r.length == pytest.approx(0.227)
    assert r.backbone.youngs_modulus == pytest.approx(168e9)
    assert all(t.offset == pytest.approx(0.008) for t in r.tendons)
    assert len(r.disks) == 12
    gaps = {round(b.s - a.s, 9) for a, b in zip(r.disks, r.disks[1:])}
    assert gaps == {0.02}


def test_seed000_hose_tendon_angles():
    r = load_robot("seed000-hose")
    distal = [math.degrees(r.tendons[i].angle) % 360 for i in r.tendons_of_section(1)]
    assert sorted(round(a) for a in distal) == [60, 180, 300]
    assert r.n_sections == 2


def test_opencr_lengths_from_config():
    assert load_robot("opencr-ftdcr-v4").section_ends == pytest.approx((0.06, 0.1225, 0.1865))
    assert load_robot("opencr-ftdcr-v6").length == pytest.approx(0.222)


def test_good_file_loads(tmp_path):
    r = load_robot(write(tmp_path, GOOD))
    assert r.tendons[0].name == "tendon_1"
    assert r.backbone.shear_modulus == pytest.approx(200e9 / 2.6)


def test_negative_length_names_file_and_key(tmp_path):
    path = write(tmp_path, GOOD.replace("length = 0.2", "length = -0.2"))
    with pytest.raises(DescriptionError) as err:
        load_robot(path)
    msg = str(err.value)
    assert str(path) in msg and "backbone.length" in msg and "> 0" in msg


def test_missing_key_names_file_and_key(tmp_path):
    path = write(tmp_path, GOOD.replace("youngs_modulus = 200e9\n", ""))
    with pytest.raises(DescriptionError) as err:
        load_robot(path)
    assert str(path) in str(err.value) and "backbone.youngs_modulus" in str(err.value) and "missing" in str(err.value)


def test_unknown_key_names_file_and_key(tmp_path):
    path = write(tmp_path, GOOD.replace("density = 7800", "density = 7800\ncolour = 3"))
    with pytest.raises(DescriptionError) as err:
        load_robot(path)
    assert str(path) in str(err.value) and "backbone.colour" in str(err.value) and "unknown key" in str(err.value)


def test_tendon_beyond_backbone(tmp_path):
    path = write(tmp_path, GOOD.replace("end = 0.2", "end = 0.3"))
    with pytest.raises(DescriptionError, match=r"tendons\[0\]\.end"):
        load_robot(path)


def test_preload_above_max(tmp_path):
    path = write(tmp_path, GOOD.replace("max_tension = 10.0", "max_tension = 10.0\nmin_tension = 11.0"))
    with pytest.raises(DescriptionError, match=r"tendons\[0\]\.min_tension"):
        load_robot(path)


def test_wrong_type(tmp_path):
    path = write(tmp_path, GOOD.replace("offset = 0.005", 'offset = "five"'))
    with pytest.raises(DescriptionError, match=r"tendons\[0\]\.offset.*expected a number"):
        load_robot(path)


def test_toml_syntax_error(tmp_path):
    path = write(tmp_path, GOOD + "\n[[[")
    with pytest.raises(DescriptionError, match="TOML syntax error"):
        load_robot(path)


def test_unknown_robot_lists_builtins():
    with pytest.raises(DescriptionError, match="seed001-tdcr"):
        load_robot("no-such-robot")


def test_unknown_kind(tmp_path):
    path = write(tmp_path, GOOD.replace('kind = "tendon-rod"', 'kind = "hovercraft"'))
    with pytest.raises(DescriptionError, match="kind.*tendon-rod"):
        load_robot(path)
