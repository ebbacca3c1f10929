"""Soil configs: every shipped soil loads, lies within the identification bounds, and bad files are rejected."""

from pathlib import Path

import pytest

from wlctl import config
from wlctl.soil.params import BOUNDS, PARAM_NAMES

SOILS = sorted(p.stem for p in (config.config_dir() / "soils").glob("*.toml"))


def test_the_required_soils_are_shipped():
    assert {"paper", "gravel", "sand", "dirt"} <= set(SOILS)


def test_paper_soil_is_the_papers_table_in_si():
    soil, env = config.load_soil("paper")
    assert soil.as_dict() == {"gamma": 1850.0, "C": 518.0, "C_a": 53.8, "phi": 0.075, "delta": 0.609,
                              "k_c": 1.93e3, "k_phi": 0.19e3, "n": 0.94}  # k_c, k_phi given in kN in the paper
    assert (env.w, env.b, env.alpha) == (1.69, 0.03, 0.785)


@pytest.mark.parametrize("name", SOILS)
def test_shipped_soils_lie_within_the_identification_bounds(name):
    soil, env = config.load_soil(name)
    for param in PARAM_NAMES:
        lo, hi = BOUNDS[param]
        assert lo <= getattr(soil, param) <= hi, param
    assert env is not None
    assert "source" in config.load_toml(config.soil_path(name))


def _write(tmp_path, text):
    path = tmp_path / "soil.toml"
    path.write_text(text)
    return path


PAPER_TEXT = (config.config_dir() / "soils" / "paper.toml").read_text()


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace("C_Pa = 518.0\n", ""), "missing C_Pa"),
    (lambda t: t.replace("n = 0.94", "n = 0.94\nk_c_kN = 1.93"), "unknown key"),
    (lambda t: t.replace("phi_rad = 0.075", 'phi_rad = "0.075"'), "must be a number"),
    (lambda t: t.replace("C_Pa = 518.0", "C_Pa = -1.0"), r"\[soil\] C_Pa must lie in \[0, 1e\+06\] Pa, got -1.0"),
    (lambda t: t.replace("C_Pa = 518.0", "C_Pa = nan"), "finite"),
    (lambda t: t.replace("phi_rad = 0.075", "phi_rad = 31"), r"phi_rad must lie in \[0, 1\] rad, got 31 \(an angle in degrees"),
    (lambda t: t.replace("gamma_kg_per_m3 = 1850.0", "gamma_kg_per_m3 = 1.6e9"), r"gamma_kg_per_m3 must lie in \[50, 6000\]"),
    (lambda t: t.replace("w_m = 1.69", "w_m = 1690"), r"\[environment\] w_m must lie in \[0.1, 10\] m, got 1690"),
    (lambda t: t.replace("b_m = 0.03", "b_m = 30"), r"\[environment\] b_m must lie in \[0.001, 0.2\] m"),
    (lambda t: t.replace("alpha_rad = 0.785", "alpha_rad = 45"), r"alpha_rad must lie in \[0, 1.5708\) rad"),
    (lambda t: t.replace("n = 0.94", "n = true"), "must be a number, got True"),
    (lambda t: t.replace("[soil]", "[soil"), "invalid TOML"),
    (lambda t: t.replace("[soil]", "[ground]"), r"missing \[soil\]"),
])
def test_bad_soil_files_are_rejected_with_a_clear_message(tmp_path, edit, message):
    with pytest.raises(config.ConfigError, match=message):
        config.load_soil(_write(tmp_path, edit(PAPER_TEXT)))


def test_unknown_soil_name_lists_the_known_ones():
    with pytest.raises(config.ConfigError, match="known: .*paper"):
        config.load_soil("moon")


@pytest.mark.parametrize("path", sorted((config.config_dir() / "soils" / "truth").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_truth_soils_load_within_the_physical_ranges(path):
    from wlctl.sim.truth_soil import load_truth_soil

    truth = load_truth_soil(path)
    assert truth.name == path.stem and truth.params.gamma > 0


def test_the_documented_input_ranges_are_the_ones_checked():
    """docs/model.md "Input ranges" lists every entry of wlctl.soil.ranges.RANGES with its range and unit."""
    from wlctl.soil.ranges import RANGES

    text = (Path(__file__).parents[1] / "docs" / "model.md").read_text()
    section = text.split("## Input ranges", 1)[1].split("\n## ", 1)[0]
    rows = {cells[0].strip("` "): cells[2].strip() for line in section.splitlines() if line.startswith("| `")
            for cells in [line.strip("|").split("|")]}
    assert rows == {name: r.text() for name, r in RANGES.items()}
