"""Configs: every shipped soil loads, lies within the identification bounds, and bad files are rejected; every
config file, through the one table reader, names the file, table and key of what is wrong."""

from pathlib import Path

import pytest

from wlctl import config
from wlctl.canbus.supervisor import load_supervisor_settings
from wlctl.control.states import LoopSettings, load_loop_settings
from wlctl.machine.filters import load_settings as load_filter_settings
from wlctl.machine.model import load_loader
from wlctl.motion.streamer import load_limits
from wlctl.planning.settings import load as load_planner_settings
from wlctl.sim.node import node_settings
from wlctl.sim.plant import load_settings as load_sim_settings
from wlctl.sim.truth_soil import load_truth_soil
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


# --------------------------------------------------------------------------- every config file through the one reader

#: The function that reads each kind of config file.
READERS = {"loop": load_loop_settings, "motion": load_limits, "bus": load_supervisor_settings,
           "estimation": load_filter_settings, "loader": load_loader, "planner": load_planner_settings,
           "sim": load_sim_settings, "node": lambda path: node_settings(path=path), "truth": load_truth_soil,
           "soil": config.load_soil}
_LOOP = "[loop]\n{}\n\n[bus]"  # a [loop] table (controller.toml has none: the code's defaults)


@pytest.mark.parametrize("reader, file, old, new, message", [
    ("loop", "controller.toml", "[bus]", _LOOP.format("period_ms = 10"),
     "[loop] has unknown key(s) period_ms; expected period_s, status_period_s,"),
    ("loop", "controller.toml", "[bus]", _LOOP.format("input_timeout_cycles = 2.5"),
     "[loop] input_timeout_cycles must be a whole number, got 2.5"),
    ("loop", "controller.toml", "[bus]", _LOOP.format("carry_pose = [-0.9, 0.9]"),
     "[loop] carry_pose must be a list of 3 finite numbers, got [-0.9, 0.9]"),
    ("loop", "controller.toml", "[bus]", _LOOP.format("period_s = 0"), "[loop] period must be > 0 s, got 0.0"),
    ("motion", "controller.toml", "lookahead_s = 0.2", 'lookahead_s = "0.2"', "[motion] lookahead_s must be a number, got '0.2'"),
    ("motion", "controller.toml", "max_jerk = [20.0, 20.0, 20.0]", "max_jerk = [20.0, 20.0, nan]",
     "[motion] max_jerk must be a list of 3 finite numbers [x_b, z_b, tilt], got [20.0, 20.0, nan]"),
    ("motion", "controller.toml", "lookahead_s = 0.2", "lookahead_s = -0.2", "[motion] lookahead must be >= 0 s, got -0.2"),
    ("bus", "controller.toml", "errors_before_down = 5 ", "errors_before_down = 5.0 ",
     "[bus] errors_before_down must be a whole number, got 5.0"),
    ("estimation", "estimation.toml", "noise_Pa = 2.0e4", "noise_kPa = 20.0",
     "[pressures] has unknown key(s) noise_kPa; expected noise_Pa, q_over_R_per_s3"),
    ("estimation", "estimation.toml", "angle_noise_rad = 2.0e-4\n", "", "[joints] is missing angle_noise_rad"),
    ("estimation", "estimation.toml", "[rate]", "[rates]", "missing [rate] table"),
    ("loader", "loader.toml", "width_m = 1.69", "width_m = 1690", "[bucket] width_m must lie in [0.1, 10] m, got 1690"),
    ("loader", "loader.toml", "blade_thickness_m = 0.03", "blade_thickness_m = 30",
     "[bucket] blade_thickness_m must lie in [0.001, 0.2] m, got 30"),
    ("loader", "loader.toml", "[machine]", "[machines]", "unknown table(s)/key(s) machines; expected name, source, machine,"),
    ("planner", "planner.toml", 'name = "fatrop"', "name = 1", "[solver] name must be a non-empty string, got 1"),
    ("planner", "planner.toml", "x0 = [0.0, 0.1, 0.0, 0.0, 0.1, 0.1]", "x0 = [0.0, 0.1]",
     "[task] x0 must be a list of 6 finite numbers [m_p, v_b, omega_b, tilt, x_b, z_b], got [0.0, 0.1]"),
    ("sim", "sim.toml", "seed = 1 ", "seed = 1.5 ", "seed must be a whole number, got 1.5"),
    ("sim", "sim.toml", 'soil = "sand"', 'soil = ""', "soil must be a non-empty string, got ''"),
    ("sim", "sim.toml", "per_dig = true", 'per_dig = "yes"', "[soil_variability] per_dig must be true or false, got 'yes'"),
    ("sim", "sim.toml", "[pile]", "[piles]", "unknown table(s)/key(s) piles; expected seed, soil, start,"),
    ("sim", "sim.toml", "deadband_rad_per_s = 0.005", "deadband_rad_per_s = inf",
     "[actuators.boom] deadband_rad_per_s must be finite, got inf"),
    ("sim", "sim.toml", "dx_m = 0.005", "dx_m = 0", "[pile] dx_m must be > 0, got 0.0"),
    ("node", "sim.toml", "max_catch_up_cycles = 10", "max_catch_up_cycles = 0", "[node] max_catch_up_cycles must be >= 1"),
    ("node", "sim.toml", "period_s = 0.01 ", "period_ms = 10 ", "[node] has unknown key(s) period_ms"),
    ("truth", "soils/truth/sand.toml", "gamma_rel_std = 0.03", "gamma_rel_sd = 0.03",
     "[variability] has unknown key(s) gamma_rel_sd; expected gamma_rel_std, C_rel_std,"),
    ("truth", "soils/truth/sand.toml", "gamma_rel_std = 0.03", "gamma_rel_std = 3",
     "[variability] gamma_rel_std must lie in [0, 1] -, got 3"),
    ("soil", "soils/sand.toml", "[environment]", "[environment.extra]\n[environment]",
     "[environment] has unknown key(s) extra; expected w_m, b_m, alpha_rad"),
])
def test_every_config_names_the_file_table_and_key(tmp_path, reader, file, old, new, message):
    """Each config reader refuses a bad file with a ConfigError that starts with the file, then names the table and
    the key and what was expected (the messages are written out here, not taken from the code)."""
    text = (config.config_dir() / file).read_text()
    assert text.count(old) == 1, old
    path = tmp_path / Path(file).name
    path.write_text(text.replace(old, new))
    with pytest.raises(config.ConfigError) as caught:
        READERS[reader](path)
    assert str(caught.value).startswith(f"{path}: {message}"), str(caught.value)


def test_a_loop_table_overrides_the_defaults_with_typed_values(tmp_path):
    assert load_loop_settings() == LoopSettings()  # the shipped controller.toml has no [loop]
    path = tmp_path / "controller.toml"
    path.write_text("[loop]\nperiod_s = 0.02\nstatus_period_s = 1\ninput_timeout_cycles = 4\ncarry_pose = [-1, 1, 0.5]\n")
    s = load_loop_settings(path)
    assert s == LoopSettings(period=0.02, status_period=1.0, input_timeout_cycles=4, carry_pose=(-1.0, 1.0, 0.5))
    assert type(s.status_period) is float and type(s.input_timeout_cycles) is int
    assert [type(v) for v in s.carry_pose] == [float] * 3
