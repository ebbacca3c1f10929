"""Shared fixtures: the paper's soil and environment, and synthetic dig records."""

import atexit
import os
import shutil
import tempfile

import pytest

from wlctl.machine.model import load_loader
from wlctl.soil import synthetic
from wlctl.soil.params import Environment, SoilParams

if not os.environ.get("WLCTL_CACHE_DIR"):  # compiled libraries (wlctl.compiled) of this session, not the user's cache;
    _CACHE = tempfile.mkdtemp(prefix="wlctl-test-cache-")  # inherited by the workers and tools the tests start
    os.environ["WLCTL_CACHE_DIR"] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, True)

PAPER_SOIL = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
PAPER_ENV = Environment(w=1.69, b=0.03, alpha=0.785)
#: The machine, whose bucket's effective blade (ρ₀, blade length) the synthetic digs use.
MACHINE = load_loader()
#: A deliberately wrong first guess (nominal soil) for identification tests.
GUESS = SoilParams(gamma=1800.0, C=1000.0, C_a=500.0, phi=0.3, delta=0.3, k_c=5000.0, k_phi=1000.0, n=1.0)


@pytest.fixture(scope="session")
def paper_soil():
    return PAPER_SOIL


@pytest.fixture(scope="session")
def paper_env():
    return PAPER_ENV


@pytest.fixture(scope="session")
def reference_dig():
    return synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE)


@pytest.fixture(scope="session")
def next_dig():
    return synthetic.dig_record(synthetic.NEXT_PATH, PAPER_SOIL, PAPER_ENV, MACHINE)


# --------------------------------------------------------------------------- tests that must run in CI

#: marker → the option that makes a skipped test with that marker fail instead, and what the tests are.  The
#: environment variable WLCTL_REQUIRE (comma-separated markers, e.g. "netns") does the same, so that CI can run the
#: README's test command unchanged (.ci/run).
REQUIRED = {"hil": ("--require-hil", "HIL"), "netns": ("--require-netns", "two-process")}


def pytest_addoption(parser):
    parser.addoption("--require-hil", action="store_true",
                     help="a skipped test marked hil fails instead (CI: the HIL tests must run, on real SocketCAN)")
    parser.addoption("--require-netns", action="store_true",
                     help="a skipped test marked netns fails instead (CI: the two-process test on udp_multicast in a "
                          "network namespace must run; root)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if not report.skipped:
        return
    from_env = {m.strip() for m in os.environ.get("WLCTL_REQUIRE", "").split(",")}
    for marker, (option, what) in REQUIRED.items():
        if item.get_closest_marker(marker) is not None and (item.config.getoption(option) or marker in from_env):
            reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
            report.outcome = "failed"
            report.longrepr = f"{option}: {what} test skipped: {reason}"
