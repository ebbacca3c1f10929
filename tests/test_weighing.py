"""Weighing the bucket after a dig, and the bulk density it gives (wlctl.control.weighing).

The unit tests check the median and eq. (1) by hand.  The closed-loop test weighs a dig of the simulated loader
(virtual time, no worker) against the plant's own meter: the truth payload (its PayloadTracker) and the dig's truth
density, which the controller never sees.
"""

from __future__ import annotations

import pytest

from rigs import Rig
from wlctl import demo
from wlctl.control.states import State
from wlctl.control.weighing import MIN_AREA, Weighing


def test_the_weight_is_the_median_of_the_last_carry_samples_and_the_density_eq_1():
    weighing = Weighing(cycles=5)
    weighing.start()
    for kg in (900.0, 100.0, 200.0, 150.0, 400.0, 160.0):  # the first falls out of the last-5 window
        weighing.add(kg)
    weight, rho = weighing.finish(area=0.05, w=1.6)
    assert weight == 160.0  # median of 100, 200, 150, 400, 160
    assert rho == pytest.approx(2000.0)  # 160 kg / (1.6 m · 0.05 m²)
    weighing.start()
    assert weighing.finish(area=0.05, w=1.6) == (None, None)  # start() forgot them: not weighed


def test_no_density_from_a_scrape_or_a_weight_that_is_not_positive():
    weighing = Weighing(cycles=3)
    weighing.add(5.0)
    assert weighing.finish(area=0.5 * MIN_AREA, w=1.7) == (5.0, None)
    weighing.start()
    weighing.add(-20.0)
    assert weighing.finish(area=0.1, w=1.7) == (-20.0, None)
    with pytest.raises(ValueError, match="weigh cycles"):
        Weighing(cycles=0)


def test_a_dig_of_the_simulated_loader_is_weighed_to_its_truth():
    """One dig on sand (template plan): the bucket weighed at the end of CARRY within 5 % of the plant's payload,
    the weighed density within 8 % of the dig's truth γ (the map's swept area against the truth's); the
    weighing is journaled and the soil estimate keeps its γ (docs/control.md, "Weighing")."""
    rig = Rig(digs=1)
    events = []
    rig.loop.dig.journal = events.append
    try:
        assert rig.run_until(lambda: rig.loop.dig_count == 1 and rig.loop.state == State.DUMP, 5000), rig.loop.status()
        entry = rig.loop.dig.dig_log[-1]
        truth = rig.plant.digs[-1]
        assert entry["payload_weighed_kg"] == pytest.approx(demo.metered(rig, 1)["payload_kg"], rel=0.05)
        assert entry["density_weighed_kg_per_m3"] == pytest.approx(truth.soil["gamma"], rel=0.08)
        weighed = [e for e in events if e["event"] == "weighed"]
        assert weighed == [{"event": "weighed", "dig": 1, "payload_kg": entry["payload_weighed_kg"],
                            "area_m2": rig.loop.dig.area, "density_kg_per_m3": entry["density_weighed_kg_per_m3"],
                            "placed_payload_kg": entry["placed_payload_kg"], "fill_factor": entry["fill_factor"]}]
        assert rig.loop.dig.soil == entry["soil"]
    finally:
        rig.close()
