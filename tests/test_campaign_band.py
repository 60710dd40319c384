"""The turbulent band applied to a run flown from Python (``sim.campaign.band_violations``)."""

from __future__ import annotations

import pytest

from magnus_mpc.cli.stack import build_stack
from sim.campaign import TURBULENT_BAND, CampaignSpec, band_violations, execute_run

#: The study's rule on turbulent-10 passes the band in 60 s: on seed 0 the rope force and
#: the drum's reel-out speed, on seed 1 the rope force only (its reel-out passes the limit
#: by less than the band's 0.5 m/s).
GRID = """\
name = "band"
entropy = 7
controllers = ["baseline"]
scenarios = ["turbulent-10"]
duration_s = 60.0
seeds = 2
"""


@pytest.fixture(scope="module")
def flown() -> list[tuple[dict, object]]:
    return [execute_run(rs, build_stack, return_run=True)  # type: ignore[misc]
            for rs in CampaignSpec.from_toml(GRID).runs()]


def test_a_run_and_its_metrics_are_judged_as_the_campaign_judges_the_row(
        flown: list[tuple[dict, object]]) -> None:
    for row, r in flown:
        assert row["status"] == "ok"
        by_row = band_violations(row)
        assert band_violations(r) == by_row
        assert band_violations(r.metrics) == by_row  # type: ignore[attr-defined]
    # the band's tolerances, not the bare limits: seed 1's reel-out is past the limit
    # but inside the band
    (_, r0), (_, r1) = flown
    assert set(band_violations(r0)) == {"rope_force_abm_max", "rope_speed_max"}
    assert set(band_violations(r1)) == {"rope_force_abm_max"}
    v = r1.metrics.violations["rope_speed_max"]  # type: ignore[attr-defined]
    assert 0.0 < v.worst_excess <= TURBULENT_BAND["rope_speed_max"]


def test_something_else_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match=r"campaign row .* Metrics or a Run, got int"):
        band_violations(42)  # type: ignore[arg-type]
