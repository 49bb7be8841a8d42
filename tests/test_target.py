import numpy as np
import pytest

from lightpen.errors import InputError
from lightpen.target import Target, builtin_target, load_target, save_target


def test_builtin_is_the_papers_table1():
    t = builtin_target("paper-table1")
    assert t.leds[:, 0].tolist() == [85, 135, 175, 185, 235, 285, 325, 335]
    assert t.leds[:, 1].tolist() == [0, 0, -5, 0, 0, 0, 5, 0]
    assert t.is_planar and np.array_equal(t.tip, np.zeros(3))
    assert load_target("paper-table1").name == "paper-table1"


def test_roundtrip(tmp_path):
    t = Target("probe A", builtin_target().leds + 0.123456789, np.array([-19.271, -0.234, -0.967]))
    save_target(t, tmp_path / "t.yaml", comment="a comment\nover two lines")
    back = load_target(tmp_path / "t.yaml")
    assert back.name == t.name
    assert np.array_equal(back.leds, t.leds) and np.array_equal(back.tip, t.tip)


def test_tip_defaults_to_origin(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("name: x\nleds: [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\n")
    assert np.array_equal(load_target(p).tip, np.zeros(3))


@pytest.mark.parametrize(
    "text, message",
    [
        ("name: x\nleds: [[0,0,0],[1,0,0]\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a YAML mapping"),
        ("name: x\n", "missing key leds"),
        ("leds: [[0,0],[1,0],[0,1],[1,1]]\n", "shape (N, 3)"),
        ("leds: [[0,0,0],[1,0,0],[0,1,0]]\n", "at least 4"),
        ("leds: [[0,0,0],[1,0,0],[0,1,0],[.nan,1,0]]\n", "NaN"),
        ("leds: [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\ntip: [0, 0]\n", "tip must have shape (3,)"),
        ("leds: [[0,0,0],[1,0,0],[0,1,0],[0,1,0]]\n", "same position"),
        ("leds: [[0,0,0],[1,0,0],[0,1,0],[a,1,0]]\n", "numeric"),
    ],
)
def test_bad_target_files(tmp_path, text, message):
    p = tmp_path / "t.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as info:
        load_target(p)
    assert message in str(info.value) and str(p) in str(info.value)


def test_led_diameter_roundtrip_and_copies(tmp_path):
    t = Target("probe B", builtin_target().leds, np.array([1.0, 2.0, 3.0]), led_diameter_mm=4.75)
    save_target(t, tmp_path / "t.yaml")
    assert "led_diameter: 4.75" in (tmp_path / "t.yaml").read_text()
    back = load_target(tmp_path / "t.yaml")
    assert back.led_diameter_mm == 4.75 and np.array_equal(back.leds, t.leds)
    # the calibrated copy keeps the LED size; with_led_diameter changes only it
    calibrated = back.with_tip([-19.0, -0.2, -1.0])
    assert calibrated.led_diameter_mm == 4.75 and calibrated.tip.tolist() == [-19.0, -0.2, -1.0]
    assert back.with_led_diameter(None).led_diameter_mm is None
    assert np.array_equal(back.with_led_diameter(3).tip, t.tip)
    assert isinstance(back.with_led_diameter(3).led_diameter_mm, float)


def test_led_diameter_is_optional(tmp_path):
    # absent (every older file) or null: unknown; a target without it is written without the key
    assert builtin_target("paper-table1").led_diameter_mm is None  # the paper gives no LED size
    p = tmp_path / "t.yaml"
    p.write_text("name: x\nleds: [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\nled_diameter: null\n")
    assert load_target(p).led_diameter_mm is None
    save_target(builtin_target(), tmp_path / "u.yaml")
    assert "led_diameter" not in (tmp_path / "u.yaml").read_text()
    assert load_target(tmp_path / "u.yaml").led_diameter_mm is None


@pytest.mark.parametrize("value", ["0", "-5", ".inf", ".nan", "'5 mm'", "true", "[5]"])
def test_bad_led_diameter(tmp_path, value):
    p = tmp_path / "t.yaml"
    p.write_text(f"name: x\nleds: [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\nled_diameter: {value}\n")
    with pytest.raises(InputError) as info:
        load_target(p)
    msg = str(info.value)
    assert "led_diameter" in msg and str(p) in msg and "\n" not in msg
    with pytest.raises(InputError):
        Target("x", builtin_target().leds, led_diameter_mm=-1.0)


def test_led_depth_roundtrip_and_range(tmp_path):
    t = Target("probe C", builtin_target().leds, led_diameter_mm=5.0, led_depth_mm=0.35)
    save_target(t, tmp_path / "t.yaml")
    assert "led_depth: 0.35" in (tmp_path / "t.yaml").read_text()
    back = load_target(tmp_path / "t.yaml")
    assert back.led_depth_mm == 0.35 and back.with_tip([1.0, 2.0, 3.0]).led_depth_mm == 0.35
    assert builtin_target().led_depth_mm == 0.0  # absent: the LEDs' centres are what is seen
    assert "led_depth" not in (save_target(builtin_target(), tmp_path / "b.yaml") or "")
    assert "led_depth" not in (tmp_path / "b.yaml").read_text()
    for value in ("1.0e+300", ".nan", "yes", "[0.1]", "-11"):
        p = tmp_path / "bad.yaml"
        p.write_text(f"leds: [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\nled_depth: {value}\n")
        with pytest.raises(InputError, match="led_depth must be a number of mm") as info:
            load_target(p)
        assert str(p) in str(info.value)
