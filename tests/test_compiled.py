"""The compiled identification library (wlctl.compiled): the same numbers as CasADi's evaluation, built once into the
cache and found by the next process, and a clean fallback when there is no compiler, it fails, or the cache cannot
be written."""

import os
import shutil
import subprocess
import sys
import time

import casadi as ca
import numpy as np
import pytest

from conftest import GUESS, MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl import compiled
from wlctl.soil import derivatives, synthetic
from wlctl.soil.identify import IdentifyOptions, identify

needs_cc = pytest.mark.skipif(shutil.which(os.environ.get("CC") or "cc") is None,
                              reason="no C compiler on this machine")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory of this test's own."""
    monkeypatch.setenv("WLCTL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("WLCTL_COMPILE", raising=False)
    return tmp_path / "cache"


def leftovers(directory) -> list[str]:
    """Anything in the cache but finished libraries: build directories, partial files."""
    return [p.name for p in directory.iterdir() if not p.name.endswith(".so")] if directory.exists() else []


@needs_cc
def test_the_compiled_functions_return_what_casadi_evaluates(cache):
    """Every per-sample function, compiled and mapped over a dig, against CasADi's own evaluation at the same inputs:
    equal to 1e-12 (the build keeps IEEE order: no fast-math)."""
    lib = derivatives.library()
    functions = lib.load()
    assert functions is not None, lib.error
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=120)
    model = derivatives.MappedModel({**record.sample, "F_N_obs": record.F_N}, PAPER_ENV.w, PAPER_ENV.b, "min_n_gamma",
                                    use_library=False)
    theta = PAPER_SOIL.as_array()
    model.values(theta)
    samples = np.column_stack([model.data[k] for k in derivatives.INPUT_FIELDS]).ravel()  # sample after sample
    for f in lib.functions:
        native = derivatives._MappedCall(f, model.n, samples, (PAPER_ENV.w, PAPER_ENV.b))(theta, model._beta.beta)
        native = [a.copy() for a in native]
        built = derivatives._MappedCall(functions[f.name()], model.n, samples, (PAPER_ENV.w, PAPER_ENV.b))(
            theta, model._beta.beta)
        assert any(np.any(a != 0.0) for a in native), f.name()  # a function with something to compare
        for a, b in zip(native, built):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)), err_msg=f.name())


@needs_cc
def test_identification_with_the_library_equals_identification_without_it():
    record = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=300),
                                 0.03, seed=4)
    assert derivatives.evaluation().startswith("compiled ")  # this process has the library (the session's cache)
    with_lib = identify(record, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(compiled=True))
    without = identify(record, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(compiled=False))
    np.testing.assert_allclose(with_lib.theta.as_array(), without.theta.as_array(), rtol=1e-9)
    for name, se in without.stderr.items():
        assert (se is None) == (with_lib.stderr[name] is None)
        if se is not None:
            assert with_lib.stderr[name] == pytest.approx(se, rel=1e-6)
    assert [s.nfev for s in with_lib.stages] == [s.nfev for s in without.stages]


@needs_cc
def test_a_library_is_built_once_and_the_next_process_finds_it(cache):
    lib = derivatives.library()
    assert lib.load() is not None, lib.error
    assert lib.build_s is not None and lib.path.parent == cache and lib.path.exists()
    assert leftovers(cache) == []
    built = lib.path.stat().st_ino  # a build moves a new file into place: another inode
    again = derivatives.library()
    assert again.path == lib.path and again.load() is not None and again.build_s is None  # found, not built
    script = "from wlctl.soil import derivatives; print(derivatives.evaluation())"
    other = subprocess.run([sys.executable, "-c", script],
                           capture_output=True, text=True, check=True, env=os.environ.copy())
    assert other.stdout.strip() == f"compiled {lib.path}"
    assert lib.path.stat().st_ino == built and sorted(p.name for p in cache.iterdir()) == [lib.path.name]


@needs_cc
def test_a_build_removes_the_libraries_of_its_name_unused_for_30_days_and_a_load_refreshes_its_libraries_mtime(cache):
    cache.mkdir()
    old = time.time() - compiled.UNUSED_S - 60
    unused, recent, other = (cache / f"identification-{'a' * 24}.so", cache / f"identification-{'b' * 24}.so",
                             cache / f"probe-{'c' * 24}.so")
    for path in (unused, recent, other):
        path.write_bytes(b"an older library")
    for path in (unused, other):
        os.utime(path, (old, old))
    lib = derivatives.library()
    assert lib.load() is not None and lib.build_s is not None, lib.error
    assert sorted(p.name for p in cache.iterdir()) == sorted([lib.path.name, recent.name, other.name])
    os.utime(lib.path, (old, old))
    assert derivatives.library().load() is not None
    assert time.time() - lib.path.stat().st_mtime < compiled.UNUSED_S  # found and used: its mtime says so


@needs_cc
def test_a_corrupted_library_in_the_cache_is_built_again(cache):
    lib = derivatives.library()
    lib.path.parent.mkdir(parents=True)
    lib.path.write_bytes(b"not a shared library")
    assert lib.load() is not None, lib.error
    assert lib.build_s is not None and lib.path.stat().st_size > 1000 and leftovers(cache) == []


def test_a_build_directory_left_by_a_killed_builder_is_removed_by_the_next_build(cache, monkeypatch):
    stale, fresh = cache / ".identification-build-stale", cache / ".identification-build-fresh"
    for d in (stale, fresh):
        d.mkdir(parents=True)
        (d / "identification.c").write_text("/* cut short */")
    old = time.time() - compiled.STALE_BUILD_S - 60
    os.utime(stale, (old, old))
    monkeypatch.setenv("CC", "false")  # the build itself fails: only the clean-up is looked at
    assert derivatives.library().load() is None
    assert not stale.exists() and fresh.exists()  # a build younger than STALE_BUILD_S may still be running


def test_the_key_follows_the_functions_and_the_compiler(cache, monkeypatch):
    x = ca.SX.sym("x")
    one = compiled.Library("probe", [ca.Function("f", [x], [2 * x])])
    assert compiled.Library("probe", [ca.Function("f", [x], [2 * x])]).key == one.key
    assert compiled.Library("probe", [ca.Function("f", [x], [3 * x])]).key != one.key
    monkeypatch.setenv("CC", "cc -march=x86-64")
    assert compiled.Library("probe", [ca.Function("f", [x], [2 * x])]).key != one.key
    with pytest.raises(ValueError, match="repeated"):
        compiled.Library("probe", [ca.Function("f", [x], [x]), ca.Function("f", [x], [x])])


@pytest.mark.parametrize("case", ["no compiler", "empty CC", "compiler fails", "cache not writable", "switched off"])
def test_without_a_library_the_caller_is_told_why_and_nothing_is_left(cache, monkeypatch, tmp_path, case):
    if case == "no compiler":
        monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    elif case == "empty CC":
        monkeypatch.setenv("CC", "  ")
    elif case == "compiler fails":
        monkeypatch.setenv("CC", "false")  # exists, exits with 1
    elif case == "cache not writable":
        cache.parent.mkdir(exist_ok=True)
        cache.write_text("a file where the cache directory should be")
    else:
        monkeypatch.setenv("WLCTL_COMPILE", "0")
    lib = derivatives.library()
    assert lib.load() is None
    expected = {"no compiler": "no C compiler", "empty CC": "no C compiler", "compiler fails": "exited with 1",
                "cache not writable": "Error",
                "switched off": "WLCTL_COMPILE=0"}[case]
    assert expected in lib.error
    assert not lib.path.exists()
    if cache.is_dir():
        assert leftovers(cache) == []
