"""The paired comparison of settings says why it has no figures
(``sim.campaign.compare_settings``'s ``note``)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import tomli_w

from magnus_mpc.cli import main
from magnus_mpc.cli.campaign import campaign_stack
from sim.campaign import CampaignSpec, compare_settings, execute_run

#: Two settings of the study's rule flown 30 s: far shorter than its cycle (about 250 s).
SHORT = {"name": "short", "entropy": 7, "controllers": ["baseline"],
         "scenarios": ["turbulent-10"], "duration_s": 30.0, "seeds": 3,
         "settings": {"default": {}, "cut": {"envelope": {"cut_out_m_s": 24.0}}}}


@pytest.fixture(scope="module")
def short_rows() -> list[dict]:
    rows = [execute_run(rs, campaign_stack) for rs in CampaignSpec.from_dict(SHORT).runs()]
    assert all(r["status"] == "ok" and r["cycles"] == 0 for r in rows)  # type: ignore[index]
    return rows  # type: ignore[return-value]


def test_a_comparison_without_pairs_says_why(short_rows: list[dict]) -> None:
    """Runs shorter than a cycle gave ``pairs = 0`` and NaN everywhere without a word."""
    (c,) = compare_settings(short_rows)
    assert c["pairs"] == 0 and math.isnan(c["power_diff_mean_W"])
    assert c["note"].startswith("no pairs")
    assert "3 without a whole cycle in a run of 30 s" in c["note"]
    assert "a run shorter than one cycle holds none" in c["note"]


def test_the_note_counts_each_cause_and_is_empty_when_every_seed_pairs(
        short_rows: list[dict]) -> None:
    rows = [dict(r) for r in short_rows]
    for r in rows:  # as if every run had held whole cycles
        r["average_power_W"] = 50e3 + 1e3 * r["seed_index"] + (r["settings"] == "cut")
    (c,) = compare_settings(rows)
    assert c["pairs"] == 3 and c["note"] == ""
    other = [r for r in rows if r["settings"] == "cut"]
    other[0]["status"], other[0]["average_power_W"] = "error", math.nan
    other[1]["average_power_W"] = math.nan
    (c,) = compare_settings(rows)
    assert c["pairs"] == 1 and math.isnan(c["power_diff_ci95_W"])
    assert c["note"].startswith("one pair, so no spread and no 95 % interval")
    assert "1 without a whole cycle" in c["note"] and "1 with a run that raised" in c["note"]
    base_rows = [r for r in rows if r["settings"] == "default" and r["seed_index"] != 2]
    (c,) = compare_settings(base_rows + other)
    assert c["pairs"] == 0 and "1 without a run of the base settings" in c["note"]


def test_the_campaign_command_prints_the_note(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    grid = tmp_path / "short.toml"
    grid.write_text(tomli_w.dumps(SHORT))
    assert main(["campaign", "--grid", str(grid), "--out", str(tmp_path / "out"),
                 "--no-figures", "--workers", "1"]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "[cut] vs [default]" in ln)
    assert line.endswith(": no pairs, so no figures; seeds left out: 3 without a whole cycle "
                         "in a run of 30 s (average_power_W is NaN: a run shorter than one "
                         "cycle holds none; fly longer runs)"), line


def test_the_summary_counts_the_runs_behind_its_power(short_rows: list[dict]) -> None:
    """The table said ``n=2 P=79.8 kW (sd -)`` where one of the two runs held a whole
    cycle: the power's mean, spread and extremes are over ``power_runs``, and the table
    says how many where not all."""
    from magnus_mpc.cli.campaign import _power_text
    from sim.campaign import summarize

    rows = [dict(r) for r in short_rows if r["settings"] == "default"]
    rows[0]["average_power_W"] = 50e3  # as if only the first run had held a whole cycle
    (s,) = summarize(rows)
    assert (s["runs"], s["power_runs"], s["power_mean_W"]) == (3, 1, 50e3)
    assert _power_text(s, math.nan) == "P=50 kW (1 with a whole cycle; one run, no sd)"
    rows[1]["average_power_W"] = 52e3
    (s,) = summarize(rows)
    assert s["power_runs"] == 2
    assert _power_text(s, math.nan) == "P=51 kW (2 with a whole cycle; sd 1.41)"
    rows[2]["average_power_W"] = 54e3
    (s,) = summarize(rows)
    assert _power_text(s, math.nan) == "P=52 kW (sd 2)"
    (s,) = summarize([dict(r) for r in short_rows if r["settings"] == "default"])
    assert s["power_runs"] == 0
    assert _power_text(s, 41e3) == "P=- kW (no whole cycle; energy/time 41 kW)"
