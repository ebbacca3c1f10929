"""A controller restarted on its run directory (wlctl.control.rundir): the pile map rebuilt from ``pile.jsonl``, a dig
in progress at the stop marked lost, and what every ``digs.jsonl`` line promises about its identification.

The closed loop runs in virtual time (wlctl.rig.VirtualRig: the simulated loader and the loop on one virtual bus), without
a worker (template plans), so each run is quick and the same for a seed.  The machine's truth pile
(``rig.plant.pile``) is the independent reference for where the soil is.
"""

import json

import numpy as np
import pytest

from wlctl import config
from wlctl.control import rundir
from wlctl.rig import VirtualRig
from wlctl.control.loop import IDENTIFICATION
from wlctl.control.recorder import Recorder
from wlctl.control.rundir import PILE_JSONL, read_digs
from wlctl.control.states import LoopSettings
from rigs import dig_until, restart

SOIL, ENV = config.load_soil("sand")
#: The payload feedback off in the restart runs: what a restart rebuilds of the pile map is under test, and with the
#: feedback on, each dig's size follows the last fill factors.  The weighed lines hold the factors all the same.
SETTINGS = LoopSettings(fill_memory=0)


@pytest.fixture(scope="module")
def two_digs_then_restart(tmp_path_factory):
    """Two digs recorded, then dig 3: by the same process (``uninterrupted``), after a restart that rebuilds the map
    (``rebuilt``), and after one that starts from the linear pile (``linear``, the control case)."""
    out = {}
    for variant in ("uninterrupted", "rebuilt", "linear"):
        run_dir = tmp_path_factory.mktemp("run")
        rig = VirtualRig("sand", seed=3, digs=0, recorder=Recorder(run_dir, background=False), settings=SETTINGS)
        try:
            dig_until(rig, 1)
            dig_until(rig, 2)
            run = {"run_dir": run_dir, "first_map": rig.loop.dig.pile.copy(), "first_log": list(rig.loop.dig.dig_log)}
            if variant != "uninterrupted":
                _, recorder, run["resumed"] = restart(rig, run_dir, resume_map=variant == "rebuilt", settings=SETTINGS)
                run["resumed_map"] = run["resumed"].pile.copy()  # the loop cuts its map (this object) in dig 3
            dig_until(rig, 3)
            rig.loop.flush_records()
            rig.loop.recorder.close()
            run.update(dig3=rig.loop.dig.dig_log[-1], removed_m2=float(rig.plant.digs[-1].removed_area_m2))
            out[variant] = run
        finally:
            rig.close()
    return out


def test_the_journal_rebuilds_the_map_the_previous_process_cut(two_digs_then_restart):
    run = two_digs_then_restart["rebuilt"]
    resumed = run["resumed"]
    assert resumed.cuts == 2 and resumed.digs_before == 2 and resumed.lost is None
    np.testing.assert_array_equal(run["resumed_map"].z, run["first_map"].z)  # the same cuts, in order, on the same grid


def test_the_journal_restores_the_fill_factors_the_previous_process_weighed(two_digs_then_restart):
    """The ``weighed`` lines give the restarted process the fill factors κ = m_w/m_placed of digs 1 and 2, in order,
    as the first process's dig log has them (wlctl.control.filling)."""
    run = two_digs_then_restart["rebuilt"]
    assert len(run["resumed"].fill_factors) == 2
    assert list(run["resumed"].fill_factors) == [d["fill_factor"] for d in run["first_log"][:2]]


def test_the_first_dig_after_a_restart_starts_where_the_pile_is(two_digs_then_restart):
    """After a restart that rebuilt the map, dig 3 is placed where the uninterrupted controller places it, and its
    record measures the soil the machine really cut: the area the controller sweeps below its map along its
    estimated tip path (its payload estimate over γ·w) agrees with the area the plant cut from its truth pile as well
    as without the restart.  Areas, not masses: the plant re-samples its soil's density for every dig (sand, seed 3,
    dig 3: 1485 kg/m³ against the controller's 1600), which no map can know.  From the untouched linear pile the plan
    is placed in front of the face the first two digs left, and the record measures soil where there is air."""
    same, rebuilt, linear = (two_digs_then_restart[v] for v in ("uninterrupted", "rebuilt", "linear"))

    def estimate_error(run):
        swept = run["dig3"]["payload_estimate_kg"] / (run["dig3"]["soil"].gamma * ENV.w)
        return abs(swept / run["removed_m2"] - 1.0)

    assert rebuilt["dig3"]["index"] == 3 and rebuilt["dig3"]["pile_x0_m"] == same["dig3"]["pile_x0_m"] > 0.1
    assert estimate_error(rebuilt) < 0.05 and estimate_error(same) < 0.05, (rebuilt["dig3"], same["dig3"])
    assert linear["dig3"]["pile_x0_m"] == 0.0 and estimate_error(linear) > 0.1, linear["dig3"]  # the test can tell


def test_every_line_says_what_became_of_its_identification(two_digs_then_restart):
    entries = read_digs(two_digs_then_restart["rebuilt"]["run_dir"]).entries
    assert [e["index"] for e in entries] == [1, 2, 3]
    for e in entries:
        assert e["identification"] == "no_worker" and e["theta"] is None, e  # the rig ran without a worker
        assert e["identification"] in IDENTIFICATION


def _journal(run_dir, *events) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / PILE_JSONL).write_text("".join(json.dumps(e) + "\n" for e in events))


def _digs_jsonl(run_dir, *indices) -> None:
    (run_dir / "digs.jsonl").write_text("".join(json.dumps({"index": i, "theta": None}) + "\n" for i in indices))


CUT = {"x_m": [0.2, 0.5, 0.8], "z_m": [0.1, 0.05, 0.3]}


@pytest.mark.parametrize("events, lost", [
    # the process stopped in the dig: started, never cut
    ([{"event": "dig_started", "dig": 2}], 2),
    # the dig finished and cut the map, but its line (written once the worker's result is in) never was
    ([{"event": "dig_started", "dig": 2}, {"event": "cut", "dig": 2, "complete": True, **CUT}], 2),
    # a fault cut the dig short: dropped on purpose, its number is reused, nothing is lost
    ([{"event": "dig_started", "dig": 2}, {"event": "cut", "dig": 2, "complete": False, **CUT}], None),
    # everything recorded
    ([], None),
])
def test_a_dig_in_progress_at_the_stop_is_marked_lost(tmp_path, events, lost):
    _journal(tmp_path, {"event": "dig_started", "dig": 1}, {"event": "cut", "dig": 1, "complete": True, **CUT}, *events)
    _digs_jsonl(tmp_path, 1)
    with Recorder(tmp_path, background=False) as recorder:
        resumed = rundir.resume(tmp_path, recorder, ENV.alpha)
    entries = read_digs(tmp_path).entries
    assert resumed.lost == lost
    if lost is None:
        assert [e["index"] for e in entries] == [1] and resumed.digs_before == 1
    else:
        assert [e["index"] for e in entries] == [1, lost] and resumed.digs_before == lost
        assert entries[-1]["identification"] == "lost" and entries[-1]["theta"] is None and entries[-1]["csv"] is None
    # a restart on the same directory again finds nothing new to mark
    with Recorder(tmp_path, background=False) as recorder:
        assert rundir.resume(tmp_path, recorder, ENV.alpha).lost is None


def test_cuts_are_replayed_in_order_and_a_torn_line_is_skipped(tmp_path):
    deep = {"x_m": [0.6, 1.0], "z_m": [0.02, 0.02]}
    _journal(tmp_path, {"event": "cut", "dig": 1, "complete": True, **CUT}, {"event": "cut", "dig": 2, "complete": True, **deep})
    with (tmp_path / PILE_JSONL).open("a") as fh:
        fh.write('{"event": "cut", "dig": 3, "x_m": [0.0')  # torn by a crash
    pile, cuts = rundir.rebuild_pile(rundir.read_pile_journal(tmp_path), ENV.alpha)
    assert cuts == 2
    # by hand: the linear pile h = x·tan α, lowered to the lowest tip height the paths passed at each x
    tan = np.tan(ENV.alpha)
    expected = {0.1: 0.1 * tan,  # neither path reaches x = 0.1
                0.4: 0.1 + (0.05 - 0.1) * (0.2 / 0.3),  # the first path, between (0.2, 0.1) and (0.5, 0.05)
                0.7: 0.02,  # both paths: the second is lower
                0.9: 0.02}  # the second path only
    for x, h in expected.items():
        assert float(pile.height(x)) == pytest.approx(min(h, x * tan), abs=1e-12), x

