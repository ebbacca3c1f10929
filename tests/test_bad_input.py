"""Malformed input (issue 12, "Bad input"): every row is a ``wlctl`` invocation that must answer clearly.

Each row runs ``wlctl.cli.main(args)`` in a process of its own, forked from a server that has imported
``wlctl.cli`` once (``multiprocessing`` forkserver: a fresh single-threaded process per row, as
``python -m wlctl.cli`` is, without paying the imports every time; :func:`test_the_rows_run_as_the_real_command`
checks that rows give the same answer through ``python -m wlctl.cli``).  A row is killed after
``HANG_GUARD_S`` (a hang guard, not a speed limit).  Every row asserts:

* the exit status (2 bad input, 3 no usable result, 0 accepted);
* stderr names what is wrong (the file, key or column, option, and the accepted range) and holds no traceback;
* on exit 2 nothing was printed on stdout (the work never started) and no file was written: the row runs in an
  empty directory, which must hold exactly the files the row expects afterwards (none for exit 2), and every
  output it names elsewhere must not exist.

Groups: unwritable outputs, incomplete JSON, the demo's --soil, numbers at the edge, impossible values in files,
unusable input files, meaningless fits, replay logs, and the small ones.  The expected messages are written out
here, not taken from the code.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
from conftest import MACHINE

from wlctl import cli, config
from wlctl.soil import record as record_io
from wlctl.soil import synthetic

HANG_GUARD_S = 300.0
DATA = Path(__file__).parent / "data"
BLF_BYTES = (DATA / "gravel-2digs.blf").stat().st_size  # the sample's size, as its header records it
CONFIGS = config.config_dir()
PAPER = (CONFIGS / "soils" / "paper.toml").read_text()
TRUTH = (CONFIGS / "soils" / "truth" / "sand.toml").read_text()
PLANNER = (CONFIGS / "planner.toml").read_text()
CONTROLLER = (CONFIGS / "controller.toml").read_text()
VIRTUAL = ["--interface", "virtual", "--channel", "bad-input"]  # sim/run rows never reach a real bus


@dataclass(frozen=True)
class Row:
    args: str  # {in}: the inputs folder; {data}: tests/data
    code: int
    says: tuple[str, ...]  # in stderr, each
    left: tuple[str, ...] = ()  # the files the row leaves in its (empty) working directory


# --------------------------------------------------------------------------- inputs


def _csv_lines():
    rec = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, *config.load_soil("paper"), MACHINE), 0.03, 3)
    lines = record_io.to_csv(rec).splitlines()
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


def _write_csv(path: Path, header, rows, prefix=b"", sep=","):
    path.write_bytes(prefix + (sep.join(header) + "\n" + "\n".join(sep.join(r) for r in rows) + "\n").encode())


def _toml(path: Path, text: str, old: str | None = None, new: str = "") -> None:
    if old is not None:
        assert old in text, old
        text = text.replace(old, new, 1)
    path.write_text(text)


def _build(d: Path) -> None:
    header, rows = _csv_lines()
    col = header.index
    _write_csv(d / "dig.csv", header, rows)
    for name, column, value in [("deep", "d", "1e6"), ("negdepth", "d", "-0.1"), ("longcontact", "L_t", "50"),
                                ("rhodeg", "rho", "57"), ("alphadeg", "alpha", "45"), ("alphaneg", "alpha", "-0.1"),
                                ("heavy", "W_load", "1e9"), ("huge-ft", "F_T", "1e12"), ("e300", "F_N", "1e300"),
                                ("late", "t", "1e11"), ("nan", "F_N", "nan"), ("text", "rho", "abc")]:
        edited = [list(r) for r in rows]
        edited[3][col(column)] = value  # data row 4: line 5 of the file
        _write_csv(d / f"{name}.csv", header, edited)
    for name, value in [("zero-forces", lambda k: "0.0"), ("flipped", lambda k: repr(1e3 * (-1) ** k))]:
        _write_csv(d / f"{name}.csv", header,
                   [[value(k) if j in (col("F_T"), col("F_N")) else c for j, c in enumerate(r)] for k, r in enumerate(rows)])
    _write_csv(d / "no-contact.csv", header, [["0.0" if j == col("d") else c for j, c in enumerate(r)] for r in rows])
    _write_csv(d / "bom.csv", header, rows, prefix=b"\xef\xbb\xbf")
    _write_csv(d / "latin1.csv", header, rows, prefix="# caf\u00e9\n".encode("latin-1"))
    _write_csv(d / "semicolon.csv", header, rows, sep=";")
    _write_csv(d / "short.csv", header, rows[:5])
    _write_csv(d / "header-only.csv", header, [])
    _write_csv(d / "t-repeat.csv", header, [rows[0], *rows[:20]])
    _write_csv(d / "ragged.csv", header, [*rows[:4], rows[4][:-1], *rows[5:]])
    (d / "empty.csv").write_text("")

    soils = {"phi-deg": ("phi_rad = 0.075", "phi_rad = 31"), "delta-deg": ("delta_rad = 0.609", "delta_rad = 35"),
             "gamma-huge": ("gamma_kg_per_m3 = 1850.0", "gamma_kg_per_m3 = 1.6e9"),
             "gamma-tonnes": ("gamma_kg_per_m3 = 1850.0", "gamma_kg_per_m3 = 1.85"),
             "cohesion-huge": ("C_Pa = 518.0", "C_Pa = 1e12"), "adhesion-neg": ("C_a_Pa = 53.8", "C_a_Pa = -1.0"),
             "kc-huge": ("k_c_N_per_m_n_plus_1 = 1930.0", "k_c_N_per_m_n_plus_1 = 1e12"),
             "kphi-neg": ("k_phi_N_per_m_n_plus_2 = 190.0", "k_phi_N_per_m_n_plus_2 = -5.0"),
             "n-zero": ("n = 0.94", "n = 0"), "n-five": ("n = 0.94", "n = 5"),
             "width-mm": ("w_m = 1.69", "w_m = 1690"), "blade-mm": ("b_m = 0.03", "b_m = 30"),
             "slope-deg": ("alpha_rad = 0.785", "alpha_rad = 45"), "slope-nan": ("alpha_rad = 0.785", "alpha_rad = nan"),
             "cohesion-text": ("C_Pa = 518.0", 'C_Pa = "518"'), "no-blade": ("b_m = 0.03\n", ""),
             "broken": ("[soil]", "[soil")}
    for name, (old, new) in soils.items():
        _toml(d / f"{name}.toml", PAPER, old, new)
    (d / "latin1.toml").write_bytes("# caf\u00e9\n".encode("latin-1") + PAPER.encode())
    _toml(d / "ctl-sand.toml", (CONFIGS / "soils" / "sand.toml").read_text())
    truths = {"truth-copy": None, "truth-phi-deg": ("phi_rad = 0.56", "phi_rad = 32"),
              "truth-surcharge": ("surcharge_fraction = 0.5", "surcharge_fraction = 2"),
              "truth-inertia": ("inertia_coefficient = 1.0", "inertia_coefficient = -1"),
              "truth-variability": ("gamma_rel_std = 0.03", "gamma_rel_std = 5"),
              "truth-length": ("surcharge_length_m = 1.0", "surcharge_length_m = 0"),
              "truth-width": ("w_m = 1.69", "w_m = 1690")}
    for name, edit in truths.items():
        _toml(d / f"{name}.toml", TRUTH, *(edit or (None,)))
    planners = {"planner-N": ("N = 50", "N = 1000000"), "planner-N-frac": ("N = 50", "N = 2.5"),
                "planner-mmin-nan": ("m_min_kg = 150.0", "m_min_kg = nan"), "planner-r-inf": ("r_m = 0.6", "r_m = inf"),
                "planner-cost": ('kind = "power2"', 'kind = "energy_per_kg"'),
                "planner-eref": ("E_ref_J = 3000.0", "E_ref_J = -3000.0")}
    for name, (old, new) in planners.items():
        _toml(d / f"{name}.toml", PLANNER, old, new)
    controllers = {"controller-wait": (None, "\n[loop]\nplan_wait_s = -5.0\n"),
                   "controller-no-backoff": ("reopen_backoff_s = 0.25", "")}
    for name, (old, added) in controllers.items():
        _toml(d / f"{name}.toml", CONTROLLER + (added if old is None else ""), old, "" if old is None else added)

    soil, _ = config.load_soil("paper")
    ident = {"theta": soil.as_dict(), "rule": "min_n_gamma", "environment": {"w": 1.69, "b": 0.03}}
    jsons = {"ident": ident, "no-env-b": {**ident, "environment": {"w": 1.69}},
             "no-theta": {k: v for k, v in ident.items() if k != "theta"},
             "theta-short": {**ident, "theta": {k: v for k, v in ident["theta"].items() if k != "n"}},
             "theta-phi-deg": {**ident, "theta": {**ident["theta"], "phi": 31.0}},
             "theta-gamma-huge": {**ident, "theta": {**ident["theta"], "gamma": 1.6e9}},
             "theta-text": {**ident, "theta": {**ident["theta"], "gamma": "1850"}},
             "env-width-mm": {**ident, "environment": {"w": 1690.0, "b": 0.03}},
             "bad-rule": {**ident, "rule": "max_fun"},
             "info-short": {**ident, "information": [[1.0, 0.0], [0.0, 1.0]]},
             "info-negative": {**ident, "information": [[-1.0 if i == j else 0.0 for j in range(8)] for i in range(8)]}}
    for name, doc in jsons.items():
        (d / f"{name}.json").write_text(json.dumps(doc))
    (d / "list.json").write_text("[1, 2]")
    (d / "nan.json").write_text(json.dumps(ident).replace('"phi": 0.075', '"phi": NaN'))
    (d / "latin1.json").write_bytes(json.dumps(ident).encode().replace(b'"rule"', b'"r\xe9gle"'))

    assert cli.main(["plan", "--json", str(d / "plan.json")]) == 0
    plan = json.loads((d / "plan.json").read_text())
    plans = {"plan-empty-settings": {**plan, "settings": {}},
             "plan-no-settings": {k: v for k, v in plan.items() if k != "settings"},
             "plan-no-alpha": {**plan, "settings": {k: v for k, v in plan["settings"].items() if k != "alpha"}},
             "plan-no-t": {k: v for k, v in plan.items() if k != "t"},
             "plan-x-short": {**plan, "x": plan["x"][:-1]},
             "plan-t-text": {**plan, "t": ["soon"] * len(plan["t"])},
             "plan-phi-deg": {**plan, "settings": {**plan["settings"], "soil": {**plan["settings"]["soil"], "phi": 31.0}}},
             "plan-width-mm": {**plan, "settings": {**plan["settings"], "w": 1690.0}},
             "plan-slope": {**plan, "settings": {**plan["settings"], "alpha": 2.0}},
             "plan-cost": {**plan, "settings": {**plan["settings"], "cost": "J/kg"}}}
    for name, doc in plans.items():
        (d / f"{name}.json").write_text(json.dumps(doc))
    (d / "plan-nan.json").write_text(json.dumps(plan).replace(str(plan["t"][1]), "NaN", 1))

    blf = (DATA / "gravel-2digs.blf").read_bytes()
    (d / "trunc.blf").write_bytes(blf[: len(blf) // 3])
    (d / "head.blf").write_bytes(blf[:200])  # the file header and the start of the first container: no frame
    (d / "junk.blf").write_bytes(b"\x00garbage" * 100)
    with can.LogReader(DATA / "sand-1dig.log") as reader, can.Logger(str(d / "whole.asc")) as writer:
        for msg in reader:
            writer.on_message_received(msg)
    asc = (d / "whole.asc").read_bytes()
    (d / "trunc.asc").write_bytes(asc[: len(asc) // 2])
    (d / "zero.log").write_text("")
    (d / "garbled.log").write_text("not a candump line\nnor this one\n")
    (d / "frames.txt").write_text((DATA / "sand-1dig.log").read_text()[:2000])
    (d / "empty-run").mkdir()
    (d / "adir").mkdir()
    (d / "afile").write_text("a file, not a directory\n")
    for name, text, mode in (("open.key", "00" * 16, 0o644), ("short.key", "abcd", 0o600), ("nothex.key", "zz" * 16, 0o600),
                             ("group-write.key", "00" * 16, 0o620)):
        (d / name).write_text(text + "\n")
        (d / name).chmod(mode)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    _build(d)
    return d


@pytest.fixture(scope="module")
def server():
    """The forkserver every row is forked from (wlctl.cli and what its commands import, imported once)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["wlctl.cli", "wlctl.planning.planner", "wlctl.planning.comparison", "wlctl.demo",
                                "wlctl.control.replay", "wlctl.soil.sensitivity", __name__])  # __name__: _invoke
    return ctx


def _invoke(argv: list[str], cwd: str, out: str, err: str) -> None:
    """In the forked process: ``wlctl argv`` in ``cwd``, stdout and stderr (the file descriptors) to files."""
    os.chdir(cwd)
    for fd, name in ((1, out), (2, err)):
        target = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(target, fd)
        os.close(target)
    try:
        code = cli.main(argv)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    sys.exit(code)


def run_row(server, row: Row, inputs: Path, workdir: Path) -> tuple[int, str, str]:
    """Run ``row`` in ``workdir`` (empty); its exit status, stdout and stderr. A hang fails the test."""
    argv = [a.replace("{in}", str(inputs)).replace("{data}", str(DATA)) for a in row.args.split()]
    out, err = workdir.parent / f"{workdir.name}.out", workdir.parent / f"{workdir.name}.err"
    proc = server.Process(target=_invoke, args=(argv, str(workdir), str(out), str(err)))
    proc.start()
    proc.join(HANG_GUARD_S)
    if proc.exitcode is None:
        proc.kill()
        proc.join()
        pytest.fail(f"hang: wlctl {' '.join(argv)} still running after {HANG_GUARD_S} s")
    return proc.exitcode, out.read_text(), err.read_text()


def check(server, row: Row, inputs: Path, tmp_path: Path) -> str:
    """Run ``row`` and assert what every row promises (module docstring); returns its stderr."""
    workdir = tmp_path / "cwd"
    workdir.mkdir(parents=True)
    code, out, err = run_row(server, row, inputs, workdir)
    assert "Traceback" not in err, err
    assert code == row.code, f"exit {code}, expected {row.code}\nstdout: {out[-2000:]}\nstderr: {err[-2000:]}"
    for text in row.says:
        text = text.replace("{in}", str(inputs))
        assert text in err, f"{text!r} not in stderr:\n{err}"
    left = sorted(p.name for p in workdir.iterdir())
    assert left == sorted(row.left), f"files left in the working directory: {left}, expected {sorted(row.left)}"
    if code == 2:
        assert out == "", f"exit 2 after work was done: stdout {out[-1000:]}"
        assert not row.left
    # the unwritable places are as they were: no missing/ made, nothing in adir/, afile still a file
    assert not (inputs / "missing").exists() and not any((inputs / "adir").iterdir()) and (inputs / "afile").is_file()
    return err


def rows(*table):
    return [pytest.param(Row(*r), id=r[0].split()[0] + ":" + "-".join(r[0].split()[1:])[:60]) for r in table]


# --------------------------------------------------------------------------- unwritable outputs

#: Where an output cannot go ({ext}: the output's suffix) and what the message says.
_WHERE = [("/proc/x{ext}", "cannot write in /proc"), ("{in}/adir", "is a directory"),
          ("{in}/missing/x{ext}", "no directory {in}/missing")]
_OUTPUT_OPTIONS = [  # command (its other arguments), the option, the output's suffix
    ("identify {in}/dig.csv", "--json", ".json"), ("predict {in}/dig.csv --params {in}/ident.json", "--out", ".csv"),
    ("sobol --samples 64", "--json", ".json"), ("sobol --samples 64 --json s.json", "--plot", ".png"),
    ("plan", "--json", ".json"), ("plan --json p.json", "--plot", ".png"),
    ("compare --plan {in}/plan.json", "--json", ".json"), ("compare --plan {in}/plan.json --json c.json", "--plot", ".png"),
    ("replay {data}/sand-1dig.log --no-worker", "--json", ".json"),
    ("replay {data}/sand-1dig.log --no-worker", "--commands", ".log"), ("demo --digs 1", "--json", ".json"),
]
UNWRITABLE = [(f"{cmd} {opt} {where.replace('{ext}', ext)}", 2, (opt, says))
              for cmd, opt, ext in _OUTPUT_OPTIONS for where, says in _WHERE]
UNWRITABLE += [
    ("plan --json p.json --plot p.xyz", 2, ("--plot p.xyz", "unknown format '.xyz'", ".png")),
    ("sobol --samples 64 --json s.json --plot bars", 2, ("--plot bars", "unknown format '(no suffix)'")),
    ("replay {data}/sand-1dig.log --no-worker --commands c.xyz", 2, ("--commands c.xyz", "unknown format '.xyz'", ".blf")),
    ("demo --digs 1 --run-dir /proc/x", 2, ("--run-dir /proc/x", "cannot write in /proc")),
    ("demo --digs 1 --run-dir {in}/afile", 2, ("--run-dir", "afile is a file, not a directory")),
    ("demo --digs 1 --run-dir {in}/afile/sub", 2, ("--run-dir", "afile is a file, not a directory")),
    (f"run {' '.join(VIRTUAL)} --duration 1 --run-dir /proc/x", 2, ("--run-dir /proc/x", "cannot write in /proc")),
    (f"run {' '.join(VIRTUAL)} --duration 1 --run-dir {{in}}/afile", 2, ("--run-dir", "afile is a file, not a directory")),
    (f"run {' '.join(VIRTUAL)} --duration 1 --run-dir {{in}}/afile/sub", 2, ("--run-dir", "afile is a file")),
    ("study sobol --quick --out /proc/x", 2, ("--out /proc/x", "cannot write in /proc")),
    ("study sobol --quick --out {in}/afile", 2, ("--out", "afile is a file, not a directory")),
]


@pytest.mark.parametrize("row", rows(*UNWRITABLE))
def test_unwritable_outputs_are_refused_before_the_work_starts(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


# --------------------------------------------------------------------------- incomplete JSON inputs

INCOMPLETE_JSON = [
    ("identify {in}/dig.csv --prior {in}/no-env-b.json --json o.json", 2, ("no-env-b.json", "'environment.b'")),
    ("predict {in}/dig.csv --params {in}/no-env-b.json --out o.csv", 2, ("no-env-b.json", "'environment.b'")),
    ("plan --params {in}/no-env-b.json --json o.json", 2, ("no-env-b.json", "'environment.b'")),
    ("identify {in}/dig.csv --prior {in}/no-theta.json --json o.json", 2, ("no-theta.json", "'theta'")),
    ("predict {in}/dig.csv --params {in}/theta-short.json --out o.csv", 2, ("theta-short.json", "theta is missing n")),
    ("plan --params {in}/theta-short.json --json o.json", 2, ("theta-short.json", "theta is missing n")),
    ("predict {in}/dig.csv --params {in}/plan.json --out o.csv", 2, ("plan.json", "'theta'", "identification result")),
    ("identify {in}/dig.csv --prior {in}/list.json --json o.json", 2, ("list.json", "got a JSON list")),
    ("identify {in}/dig.csv --prior {in}/nan.json --json o.json", 2, ("nan.json", "NaN is not a JSON number")),
    ("identify {in}/dig.csv --prior {in}/theta-text.json --json o.json", 2, ("theta.gamma must be a number", "'1850'")),
    ("predict {in}/dig.csv --params {in}/bad-rule.json --out o.csv", 2, ("bad-rule.json", "rule 'max_fun'")),
    ("identify {in}/dig.csv --prior {in}/dig.csv --json o.json", 2, ("dig.csv", "not valid JSON")),
    ("identify {in}/dig.csv --prior {in}/ident.json --memory 0.5 --json o.json", 2, ("ident.json", "no 'information'")),
    ("identify {in}/dig.csv --prior {in}/info-short.json --memory 0.5 --json o.json", 2,
     ("info-short.json: information", "8x8 matrix")),
    ("identify {in}/dig.csv --prior {in}/info-negative.json --memory 0.5 --json o.json", 2,
     ("info-negative.json: information", "positive semi-definite")),
    ("identify {in}/dig.csv --memory 0.5 --json o.json", 2, ("--memory needs --prior",)),
    ("identify {in}/dig.csv --prior {in}/ident.json --memory 0.5 --no-refine --json o.json", 2, ("--memory needs stage 4",)),
    ("compare --plan {in}/plan-empty-settings.json --json o.json", 2, ("plan-empty-settings.json", "'settings.soil'")),
    ("compare --plan {in}/plan-no-settings.json --json o.json", 2, ("plan-no-settings.json", "'settings.soil'")),
    ("compare --plan {in}/plan-no-alpha.json --json o.json", 2, ("plan-no-alpha.json", "'settings.alpha'")),
    ("compare --plan {in}/plan-no-t.json --json o.json", 2, ("plan-no-t.json", "no 't'", "a plan (wlctl plan --json)")),
    ("compare --plan {in}/plan-x-short.json --json o.json", 2, ("plan-x-short.json", "x N+1 rows")),
    ("compare --plan {in}/plan-t-text.json --json o.json", 2, ("plan-t-text.json", "arrays of numbers")),
    ("compare --plan {in}/plan-nan.json --json o.json", 2, ("plan-nan.json", "NaN is not a JSON number")),
    ("compare --plan {in}/ident.json --json o.json", 2, ("ident.json", "no 't'")),
]


@pytest.mark.parametrize("row", rows(*INCOMPLETE_JSON))
def test_incomplete_json_inputs_name_the_file_and_key(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


# --------------------------------------------------------------------------- the demo's --soil

DEMO_SOIL = [
    ("demo --digs 1 --soil {in}/ctl-sand.toml", 2, ("ctl-sand.toml", "a controller soil file", "inertia_coefficient")),
    ("demo --digs 1 --soil {in}/truth-phi-deg.toml", 2, ("truth-phi-deg.toml", "phi_rad", "[0, 1] rad, got 32")),
    ("demo --digs 1 --soil paper", 2, ("unknown truth soil 'paper'", "dirt, gravel, sand")),
    ("demo --digs 1 --soil {in}/missing.toml", 2, ("missing.toml: cannot read",)),
    ("demo --digs 1 --soil {in}/truth-copy.toml --json demo.json", 0, ("dig 1/1 ... done",), ("demo.json",)),
]


@pytest.mark.parametrize("row", rows(*DEMO_SOIL))
def test_the_demo_takes_a_truth_soil_file(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)
    if row.code == 0:
        doc = json.loads((tmp_path / "cwd" / "demo.json").read_text())
        assert doc["soil"].endswith("truth-copy.toml") and doc["nominal"] == "sand" and doc["digs"][0]["theta"]


# --------------------------------------------------------------------------- numbers at the edge (options)

_SIM = f"sim {' '.join(VIRTUAL)}"
_RUN = f"run {' '.join(VIRTUAL)} --no-worker"
NUMBERS = [
    *[(f"plan --m-min {v} --json o.json", 2, ("argument --m-min", "[0, 10000] kg", repr(v)))
      for v in ("nan", "inf", "-5", "1e9")],
    ("plan --m-min abc --json o.json", 2, ("argument --m-min", "must be a number, got 'abc'")),
    *[(f"{cmd} --cost energy_per_kg --json o.json", 2, ("argument --cost", "invalid choice: 'energy_per_kg'",
                                                        "'power2', 'energy'")) for cmd in ("plan", "demo --digs 1")],
    *[(f"plan --alpha {v} --json o.json", 2, ("argument --alpha", "[0, 1.5708) rad")) for v in ("nan", "2", "-0.1", "45")],
    ("identify {in}/dig.csv --seed -1 --json o.json", 2, ("argument --seed", ">= 0, got '-1'")),
    ("identify {in}/dig.csv --seed 1.5 --json o.json", 2, ("argument --seed", "whole number, got '1.5'")),
    ("identify {in}/dig.csv --starts 0 --json o.json", 2, ("argument --starts", "[1, 1000]")),
    ("identify {in}/dig.csv --memory 1.5 --json o.json", 2, ("argument --memory", "[0, 1]")),
    ("identify {in}/dig.csv --memory nan --json o.json", 2, ("argument --memory", "[0, 1]")),
    ("identify {in}/dig.csv --starts 1000000000 --json o.json", 2, ("argument --starts", "[1, 1000]")),
    ("sobol --samples 0 --json o.json", 2, ("argument --samples", "[2, 65536]")),
    ("sobol --samples 100 --json o.json", 2, ("power of two", "100")),
    ("sobol --seed -1 --json o.json", 2, ("argument --seed", ">= 0")),
    (f"{_SIM} --seed -1 --duration 1", 2, ("argument --seed", ">= 0, got '-1'")),
    *[(f"{_SIM} --duration {v}", 2, ("argument --duration", "(0, 1e+09] s")) for v in ("0", "-5", "nan", "inf")],
    *[(f"{_SIM} --duration 1 --command-timeout {v}", 2, ("argument --command-timeout", "(0, 10] s"))
      for v in ("nan", "inf", "0", "1000")],
    (f"{_SIM} --duration 1 --command-timeout 0.001", 2, ("command_timeout must be finite and >= period",)),
    *[(f"{_RUN} --duration {v}", 2, ("argument --duration", "(0, 1e+09] s")) for v in ("0", "-5", "nan", "inf")],
    ("demo --digs 0", 2, ("argument --digs", "[1, 1000]")),
    ("demo --digs 1e6", 2, ("argument --digs", "whole number")),
    ("demo --digs 1 --seed -1", 2, ("argument --seed", ">= 0")),
    ("demo --digs 1 --seed nan", 2, ("argument --seed", "whole number, got 'nan'")),
    ("study sobol --quick --workers 0 --out s", 2, ("argument --workers", "[1, 256]")),
    ("study sobol --quick --workers 100000 --out s", 2, ("argument --workers", "[1, 256]")),
]


@pytest.mark.parametrize("row", rows(*NUMBERS))
def test_numbers_are_checked_at_the_edge(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


# --------------------------------------------------------------------------- impossible values in files

IMPOSSIBLE = [
    # controller soil files: every key, through every command that reads one
    ("identify {in}/dig.csv --soil {in}/phi-deg.toml --json o.json", 2,
     ("phi-deg.toml: [soil] phi_rad must lie in [0, 1] rad, got 31", "degrees")),
    ("plan --soil {in}/phi-deg.toml --json o.json", 2, ("phi-deg.toml", "phi_rad")),
    ("run " + " ".join(VIRTUAL) + " --no-worker --duration 1 --soil {in}/phi-deg.toml", 2, ("phi-deg.toml", "phi_rad")),
    ("replay {data}/sand-1dig.log --no-worker --soil {in}/phi-deg.toml", 2, ("phi-deg.toml", "phi_rad")),
    ("compare --plan {in}/plan.json --soil {in}/phi-deg.toml --json o.json", 2, ("phi-deg.toml", "phi_rad")),
    ("predict {in}/dig.csv --params {in}/phi-deg.toml --out o.csv", 2, ("phi-deg.toml", "phi_rad")),
    ("sobol --soil {in}/phi-deg.toml --json o.json", 2, ("phi-deg.toml", "phi_rad")),
    ("identify {in}/dig.csv --soil {in}/delta-deg.toml --json o.json", 2, ("delta_rad must lie in [0, 1] rad", "35")),
    ("plan --soil {in}/gamma-huge.toml --json o.json", 2, ("gamma_kg_per_m3 must lie in [50, 6000] kg/m^3",)),  # hung
    ("identify {in}/dig.csv --soil {in}/gamma-tonnes.toml --json o.json", 2, ("gamma_kg_per_m3", "[50, 6000]", "1.85")),
    ("identify {in}/dig.csv --soil {in}/cohesion-huge.toml --json o.json", 2, ("C_Pa must lie in [0, 1e+06] Pa",)),
    ("identify {in}/dig.csv --soil {in}/adhesion-neg.toml --json o.json", 2, ("C_a_Pa must lie in [0, 1e+06] Pa",)),
    ("identify {in}/dig.csv --soil {in}/kc-huge.toml --json o.json", 2, ("k_c_N_per_m_n_plus_1", "[0, 1e+07]")),
    ("identify {in}/dig.csv --soil {in}/kphi-neg.toml --json o.json", 2, ("k_phi_N_per_m_n_plus_2", "[0, 1e+09]")),
    ("identify {in}/dig.csv --soil {in}/n-zero.toml --json o.json", 2, ("[soil] n must lie in [0.05, 3]",)),
    ("identify {in}/dig.csv --soil {in}/n-five.toml --json o.json", 2, ("[soil] n must lie in [0.05, 3]",)),
    ("identify {in}/dig.csv --soil {in}/width-mm.toml --json o.json", 2, ("[environment] w_m must lie in [0.1, 10] m",)),
    ("plan --soil {in}/width-mm.toml --json o.json", 2, ("width-mm.toml", "w_m", "1690")),
    ("identify {in}/dig.csv --soil {in}/blade-mm.toml --json o.json", 2, ("b_m must lie in [0.001, 0.2] m",)),
    ("plan --soil {in}/slope-deg.toml --json o.json", 2, ("alpha_rad must lie in [0, 1.5708) rad", "degrees")),
    ("plan --soil {in}/slope-nan.toml --json o.json", 2, ("alpha_rad must be finite",)),
    ("identify {in}/dig.csv --soil {in}/cohesion-text.toml --json o.json", 2, ("C_Pa must be a number, got '518'",)),
    ("identify {in}/dig.csv --soil {in}/no-blade.toml --json o.json", 2, ("[environment] is missing b_m",)),
    # truth soil files (the simulator's)
    (f"{_SIM} --duration 1 --soil {{in}}/truth-surcharge.toml", 2, ("surcharge_fraction must lie in [0, 1]",)),
    (f"{_SIM} --duration 1 --soil {{in}}/truth-inertia.toml", 2, ("inertia_coefficient must lie in [0, 10]",)),
    (f"{_SIM} --duration 1 --soil {{in}}/truth-variability.toml", 2, ("[variability] gamma_rel_std must lie in [0, 1]",)),
    (f"{_SIM} --duration 1 --soil {{in}}/truth-length.toml", 2, ("surcharge_length_m must lie in [0.1, 10] m",)),
    (f"{_SIM} --duration 1 --soil {{in}}/truth-phi-deg.toml", 2, ("phi_rad must lie in [0, 1] rad, got 32",)),
    ("demo --digs 1 --soil {in}/truth-width.toml", 2, ("truth-width.toml: [environment] w_m", "[0.1, 10] m")),
    (f"{_SIM} --duration 1 --soil {{in}}/ctl-sand.toml", 2, ("a controller soil file", "surcharge_length_m")),
    # dig-record columns
    ("identify {in}/deep.csv --json o.json", 2, ("deep.csv, line 5, column 'd'", "[0, 10] m", "1000000.0")),
    ("sobol --dig {in}/deep.csv --json o.json", 2, ("deep.csv, line 5, column 'd'",)),
    ("predict {in}/deep.csv --params {in}/ident.json --out o.csv", 2, ("deep.csv, line 5, column 'd'",)),
    ("identify {in}/negdepth.csv --json o.json", 2, ("column 'd'", "got -0.1")),
    ("identify {in}/longcontact.csv --json o.json", 2, ("column 'L_t'", "[0, 10] m")),
    ("identify {in}/rhodeg.csv --json o.json", 2, ("column 'rho'", "got 57.0", "degrees")),
    ("identify {in}/alphadeg.csv --json o.json", 2, ("column 'alpha'", "[0, 1.5708) rad")),
    ("identify {in}/alphaneg.csv --json o.json", 2, ("column 'alpha'", "got -0.1")),
    ("identify {in}/heavy.csv --json o.json", 2, ("column 'W_load'", "[0, 1e+07] N")),
    ("identify {in}/huge-ft.csv --json o.json", 2, ("column 'F_T'", "[-1e+07, 1e+07] N")),  # was success: true
    ("identify {in}/e300.csv --json o.json", 2, ("column 'F_N'", "1e+300")),
    ("identify {in}/late.csv --json o.json", 2, ("column 't'", "[-1e+10, 1e+10] s")),
    ("identify {in}/nan.csv --json o.json", 2, ("line 5, column 'F_N'", "not finite")),
    ("identify {in}/text.csv --json o.json", 2, ("line 5, column 'rho'", "not a number: 'abc'")),
    # values in identification results and plans
    ("identify {in}/dig.csv --prior {in}/theta-phi-deg.json --json o.json", 2, ("theta.phi must lie in [0, 1] rad",)),
    ("predict {in}/dig.csv --params {in}/theta-gamma-huge.json --out o.csv", 2, ("theta.gamma", "[50, 6000]")),
    ("plan --params {in}/env-width-mm.json --json o.json", 2, ("environment.w must lie in [0.1, 10] m",)),
    ("compare --plan {in}/plan-phi-deg.json --json o.json", 2, ("settings.soil.phi must lie in [0, 1] rad",)),
    ("compare --plan {in}/plan-width-mm.json --json o.json", 2, ("settings.w must lie in [0.1, 10] m",)),
    ("compare --plan {in}/plan-slope.json --json o.json", 2, ("settings.alpha must lie in [0, 1.5708) rad",)),
    # controller configs (wlctl run --config)
    (f"run {' '.join(VIRTUAL)} --no-worker --duration 1 --config {{in}}/controller-wait.toml", 2,
     ("controller-wait.toml", "plan_wait", ">= 0 s, got -5.0")),
    (f"run {' '.join(VIRTUAL)} --no-worker --duration 1 --config {{in}}/controller-no-backoff.toml", 2,
     ("controller-no-backoff.toml", "[bus]", "reopen_backoff_s")),
    (f"run {' '.join(VIRTUAL)} --no-worker --duration 1 --config {{in}}/missing.toml", 2,
     ("missing.toml: cannot read",)),
    # planner configs
    ("plan --config {in}/planner-N.toml --json o.json", 2, ("planner-N.toml", "N in [2, 1000]")),
    ("plan --config {in}/planner-N-frac.toml --json o.json", 2, ("[horizon] N must be a whole number, got 2.5",)),
    ("plan --config {in}/planner-mmin-nan.toml --json o.json", 2, ("planner-mmin-nan.toml: [task] m_min_kg must be finite, got nan",)),  # hung
    ("plan --config {in}/planner-r-inf.toml --json o.json", 2, ("planner-r-inf.toml: [bucket] r_m must be finite, got inf",)),
    ("plan --config {in}/planner-cost.toml --json o.json", 2,
     ("planner-cost.toml", "unknown cost 'energy_per_kg'; choose one of power2, energy")),
    ("plan --config {in}/planner-eref.toml --json o.json", 2, ("planner-eref.toml", "E_ref > 0 J", "E_ref -3000.0")),
    ("compare --plan {in}/plan-cost.json --json o.json", 2, ("plan-cost.json: settings.cost must be one of power2, energy, got 'J/kg'",)),
    ("compare --plan {in}/plan.json --config {in}/planner-mmin-nan.toml --json o.json", 2, ("[task] m_min_kg must be finite",)),
]


@pytest.mark.parametrize("row", rows(*IMPOSSIBLE))
def test_impossible_values_in_files_are_refused_with_their_range(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


# --------------------------------------------------------------------------- unusable input files

UNUSABLE = [
    ("identify {in}/missing.csv --json o.json", 2, ("missing.csv: cannot read: No such file",)),
    ("identify {in}/adir --json o.json", 2, ("adir: cannot read: Is a directory",)),
    ("identify {in}/empty.csv --json o.json", 2, ("empty.csv: no header row",)),
    ("identify {in}/header-only.csv --json o.json", 2, ("header-only.csv", "0 data row(s); at least 10")),
    ("identify {in}/short.csv --json o.json", 2, ("short.csv", "5 data row(s); at least 10")),
    ("identify {in}/t-repeat.csv --json o.json", 2, ("t-repeat.csv, line 3, column 't'", "increase strictly")),
    ("identify {in}/ragged.csv --json o.json", 2, ("ragged.csv, line 6", "7 cells, header has 8")),
    ("identify {in}/semicolon.csv --json o.json", 2, ("semicolon.csv, line 1", "missing column", "it is not comma-separated")),
    ("identify {in}/dig.csv --soil {in}/missing.toml --json o.json", 2, ("missing.toml: cannot read",)),
    ("identify {in}/dig.csv --soil {in}/broken.toml --json o.json", 2, ("broken.toml: invalid TOML",)),
    ("identify {in}/dig.csv --soil {in}/truth-copy.toml --json o.json", 2, ("truth-copy.toml", "unknown key(s)")),
    ("identify {in}/dig.csv --soil moon --json o.json", 2, ("unknown soil 'moon'", "paper")),
    ("identify {in}/dig.csv --rom phi,k_c --json o.json", 2, ("--rom", "cannot fix k_c")),
    ("identify {in}/dig.csv --rom phi,phi --json o.json", 2, ("repeated",)),
    ("predict {in}/dig.csv --params {in}/missing.json --out o.csv", 2, ("missing.json: cannot read",)),
    ("plan --config {in}/missing.toml --json o.json", 2, ("missing.toml: cannot read",)),
    ("plan --config {in}/phi-deg.toml --json o.json", 2, ("phi-deg.toml: missing [horizon] table",)),
    ("compare --plan {in}/missing.json --json o.json", 2, ("missing.json: cannot read",)),
    ("compare --plan {in}/adir --json o.json", 2, ("adir: cannot read",)),
    ("sobol --dig {in}/missing.csv --json o.json", 2, ("missing.csv: cannot read",)),
    ("sobol --dig {in}/no-contact.csv --samples 64 --json o.json", 2, ("no sample in contact",)),
    (f"{_SIM} --duration 1 --soil moon", 2, ("unknown truth soil 'moon'",)),
    (f"{_RUN} --duration 1 --soil moon", 2, ("unknown soil 'moon'",)),
    *((f"{cmd} --duration 1 --key-file {{in}}/{name}", 2, (f"{name}", says)) for cmd in (_SIM, _RUN) for name, says in (
        ("missing.key", "No such file"), ("adir", "not a regular file"), ("open.key", "mode 0644 lets others use it"),
        ("group-write.key", "mode 0620"), ("short.key", "not 32 hexadecimal digits"),
        ("nothex.key", "not 32 hexadecimal digits"))),
    ("keygen {in}/afile", 2, ("afile exists", "never overwritten")),
    ("keygen {in}/missing/k.key", 2, ("missing/k.key", "No such file")),
]


@pytest.mark.parametrize("row", rows(*UNUSABLE))
def test_unusable_input_files_are_named(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


# --------------------------------------------------------------------------- meaningless identifications (exit 3)

MEANINGLESS = [
    ("identify {in}/zero-forces.csv --json o.json", 3,
     ("no usable soil estimate from", "zero-forces.csv", "the measured F_T is zero in every sample"), ("o.json",)),
    ("identify {in}/flipped.csv --json o.json", 3,
     ("flipped.csv", "the fit explains almost nothing of F_T", "of F_N"), ("o.json",)),
]


@pytest.mark.parametrize("row", rows(*MEANINGLESS))
def test_a_meaningless_fit_is_not_reported_as_a_success(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)
    doc = json.loads((tmp_path / "cwd" / "o.json").read_text())
    assert doc["success"] is False and len(doc["fit_problems"]) == 2


# --------------------------------------------------------------------------- replay logs

REPLAY = [
    ("replay {in}/zero.log --no-worker --json r.json", 3, ("zero.log: 0 bytes", "no input frame could be fed"), ("r.json",)),
    ("replay {in}/trunc.blf --no-worker --json r.json", 0,
     ("truncated", f"trunc.blf: {BLF_BYTES // 3} of the {BLF_BYTES} bytes"), ("r.json",)),
    ("replay {in}/head.blf --no-worker --json r.json", 3,
     (f"head.blf: 200 of the {BLF_BYTES} bytes", "no input frame"), ("r.json",)),
    ("replay {in}/trunc.asc --no-worker --json r.json", 0, ("truncated", "trunc.asc: no 'End TriggerBlock' at its end"),
     ("r.json",)),
    ("replay {in}/whole.asc --no-worker --json r.json", 0, (), ("r.json",)),
    ("replay {in}/junk.blf --no-worker --json r.json", 3, ("unreadable", "junk.blf", "no input frame"), ("r.json",)),
    ("replay {in}/garbled.log --no-worker --json r.json", 3, ("unparsable", "garbled.log:1", "no input frame"),
     ("r.json",)),
    ("replay {in}/frames.txt --no-worker", 2, ("frames.txt: not a CAN log python-can reads", ".blf")),
    ("replay {in}/missing.log --no-worker", 2, ("missing.log: no such log file or run directory",)),
    ("replay {in}/empty-run --no-worker", 2, ("empty-run: no CAN log",)),
    ("replay {data}/sand-1dig.log --no-worker --soil {in}/truth-copy.toml", 2, ("truth-copy.toml", "unknown key(s)")),
    ("replay {data}/sand-1dig.log --no-worker --json r.json", 0, (), ("r.json",)),  # no commands log unless asked
    ("replay {data}/sand-1dig.log --no-worker --json r.json --commands c.log", 0, (), ("c.log", "r.json")),
]


@pytest.mark.parametrize("row", rows(*REPLAY))
def test_replay_says_what_it_could_not_read(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)
    if row.left:
        summary = json.loads((tmp_path / "cwd" / "r.json").read_text())
        assert bool(summary["log"]["inputs_fed"]) == (row.code == 0)
        assert summary["commands_log"] == ("c.log" if "c.log" in row.left else None)
    if "trunc." in row.args or "whole." in row.args:
        summary = json.loads((tmp_path / "cwd" / "r.json").read_text())
        assert summary["log"]["skipped"] == ({"truncated": 1} if "trunc." in row.args else {})
    if "trunc.blf" in row.args or "whole.asc" in row.args:  # the frames before the cut are replayed
        assert summary["digs_found"] == 1  # trunc.blf: the first of the sample's two digs; whole.asc: the sand dig


# --------------------------------------------------------------------------- the small ones

SMALL = [
    ("identify {in}/bom.csv --json o.json", 0, (), ("o.json",)),
    ("identify {in}/latin1.csv --json o.json", 2, ("latin1.csv: not UTF-8 text",)),
    ("identify {in}/dig.csv --soil {in}/latin1.toml --json o.json", 2, ("latin1.toml: not UTF-8 text",)),
    ("predict {in}/dig.csv --params {in}/latin1.json --out o.csv", 2, ("latin1.json: not UTF-8 text",)),
    (f"{_SIM} --seed -1 --duration 1", 2, ("argument --seed", ">= 0")),
    (f"{_SIM} --duration 0", 2, ("argument --duration",)),
    (f"{_SIM} --duration -5", 2, ("argument --duration",)),
    ("keygen k.key", 0, ("wrote a new 128-bit key to k.key", "mode 0600"), ("k.key",)),
]


@pytest.mark.parametrize("row", rows(*SMALL))
def test_the_small_ones(server, inputs, tmp_path, row):
    check(server, row, inputs, tmp_path)


def test_an_output_that_is_a_pipe_is_written_in_place_and_a_link_keeps_pointing_at_its_file(server, inputs, tmp_path):
    """``--json /dev/stdout``, a named pipe: not replaced by a file (the rename of an atomic write would do that);
    a symbolic link: its target gets the output, the link stays a link."""
    pipe, target, link = tmp_path / "pipe.json", tmp_path / "target.json", tmp_path / "link.json"
    os.mkfifo(pipe)
    target.write_text("old\n")
    link.symlink_to(target)
    reader = subprocess.Popen(["cat", str(pipe)], stdout=subprocess.PIPE)
    try:
        check(server, Row(f"identify {{in}}/dig.csv --json {pipe}", 0, ()), inputs, tmp_path / "a")
        piped, _ = reader.communicate(timeout=HANG_GUARD_S)  # a hang guard: cat waits for a writer of the pipe
    finally:
        reader.kill()
    assert stat.S_ISFIFO(pipe.lstat().st_mode) and json.loads(piped)["success"] is True
    check(server, Row(f"identify {{in}}/dig.csv --json {link}", 0, ()), inputs, tmp_path / "b")
    assert link.is_symlink() and json.loads(target.read_text())["success"] is True
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".json")) == ["link.json", "pipe.json",
                                                                                       "target.json"]


def test_the_simulated_machine_is_told_its_bus_and_the_controller_defaults_to_can0(capsys):
    """``wlctl sim`` never picks a bus by itself (on a gateway a default would put fake sensor frames on the real
    machine's bus); ``wlctl run`` defaults to the production can0, as drivers/wlctl.service runs it."""
    parser = cli.build_parser()
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["sim"])
    assert exc.value.code == 2 and "--channel" in capsys.readouterr().err
    assert parser.parse_args(["run"]).channel == "can0"
    assert parser.parse_args(["replay", "x.log"]).commands is None


# --------------------------------------------------------------------------- the harness itself


@pytest.mark.parametrize("row", rows(UNWRITABLE[0], INCOMPLETE_JSON[0], NUMBERS[0], IMPOSSIBLE[0], SMALL[0],
                                     MEANINGLESS[0]))
def test_the_rows_run_as_the_real_command(server, inputs, tmp_path, row):
    """``python -m wlctl.cli`` gives a row the same exit status and stderr as the forked runner."""
    forked = check(server, row, inputs, tmp_path)
    workdir = tmp_path / "real"
    workdir.mkdir()
    argv = [a.replace("{in}", str(inputs)) for a in row.args.split()]
    real = subprocess.run([sys.executable, "-m", "wlctl.cli", *argv], cwd=workdir, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert real.returncode == row.code and real.stderr == forked
    assert sorted(p.name for p in workdir.iterdir()) == sorted(row.left)
