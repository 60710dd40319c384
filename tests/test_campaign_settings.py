"""Campaign settings axis: named controller-stack settings flown on the same seeds, and
their paired comparison (``sim.campaign.compare_settings``)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from magnus_mpc.cli import main
from magnus_mpc.cli.campaign import campaign_row_extras, campaign_stack, preset_path
from magnus_mpc.cli.stack import build_stack
from magnus_mpc.estimation.ukf import UKFConfig
from magnus_mpc.settings import StackSettings
from sim.campaign import CampaignSpec, compare_settings, load_results, run_campaign, summarize
from sim.closed_loop import run as fly

GRID = """\
name = "settings"
entropy = 31337
controllers = ["mpc"]
estimators = ["ukf"]
scenarios = ["turbulent-10"]
seeds = 3
duration_s = 120.0

[settings.default]
[settings.same.envelope]
cut_out_m_s = {cut_out}
[settings.psd]
file = "psd.toml"
"""
PSD = "[ukf]\naccel_psd_m2_s3 = {psd}\n"


def _grid(tmp_path: Path) -> Path:
    from magnus_mpc.control.supervisor import EnvelopeConfig

    (tmp_path / "psd.toml").write_text(PSD.format(psd=3.0 * UKFConfig().accel_psd_m2_s3))
    g = tmp_path / "grid.toml"
    g.write_text(GRID.format(cut_out=EnvelopeConfig().cut_out_m_s))
    return g


def test_grids_without_settings_keep_their_run_ids() -> None:
    # ids recorded before the settings axis existed: old campaign folders still resume
    ids = {"fault-matrix": ("r00000-a7d4da9ad0", "r00021-a88976e63e"),
           "power-curve": ("r00000-4dcecaebb7", "r00017-28652c1bc1"),
           "campaign-200": ("r00000-9d0e7b568c", "r00199-0badd80efc")}
    for name, (first, last) in ids.items():
        runs = CampaignSpec.from_toml(preset_path(name)).runs()
        assert (runs[0].run_id, runs[-1].run_id) == (first, last)
        assert {r.settings for r in runs} == {"default"} and not runs[0].settings_doc


def test_settings_multiply_the_grid_and_share_the_seeds(tmp_path: Path) -> None:
    spec = CampaignSpec.from_toml(_grid(tmp_path))
    runs = spec.runs()
    assert spec.n_runs == len(runs) == 3 * 3 and list(spec.settings) == ["default", "same",
                                                                           "psd"]
    assert spec.settings["psd"] == {"ukf": {"accel_psd_m2_s3": 3.0 * UKFConfig().accel_psd_m2_s3}}
    assert len({r.run_id for r in runs}) == len(runs)
    for j in range(3):  # common random numbers across the settings of one seed
        assert len({r.seed for r in runs if r.seed_index == j}) == 1
    assert runs[2].stack_settings() == StackSettings(ukf=UKFConfig(
        accel_psd_m2_s3=3.0 * UKFConfig().accel_psd_m2_s3))
    assert runs[0].stack_settings() == StackSettings()
    # the spec round-trips through spec.json's form without the file
    assert CampaignSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec


@pytest.mark.parametrize("table, words", [
    ("[settings]\n", ["settings", "non-empty"]),
    ("[settings.a.mpc]\nhorizon = 5.0\n", ["settings.a", "horizon"]),
    ("[settings.a.mpc]\nw_econ = -1.0\n", ["settings.a", "w_econ", "-1"]),
    ("[settings.a.ukf]\naccel_psd_m2_s3 = 'x'\n", ["settings.a", "accel_psd_m2_s3"]),
    ("[settings.a.world]\nx = 1\n", ["settings.a", "world", "allowed"]),
    ("[settings.a]\nw_econ = 3.0\n", ["settings.a", "w_econ", "table"]),
    ("[settings.a]\nfile = 'nowhere.toml'\n", ["settings.a", "nowhere.toml"]),
    ("[settings.a]\nfile = 'x.toml'\n[settings.a.mpc]\nw_econ = 1.0\n",
     ["settings.a", "file", "alone"]),
    ("[settings.a]\nfile = 3\n", ["settings.a", "file", "path", "3"]),
])
def test_bad_settings_are_a_value_error_naming_the_entry(table: str, words: list[str]) -> None:
    with pytest.raises(ValueError) as e:
        CampaignSpec.from_toml("controllers = ['mpc']\n" + table)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_an_error_in_a_settings_file_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "bad.toml").write_text("[mpc]\nw_econ = 'x'\n")
    g = tmp_path / "g.toml"
    g.write_text("controllers = ['mpc']\n[settings.a]\nfile = 'bad.toml'\n")
    with pytest.raises(ValueError) as e:
        CampaignSpec.from_toml(g)
    assert "settings.a" in str(e.value) and "bad.toml" in str(e.value)
    assert "w_econ" in str(e.value)


def test_an_error_in_a_grid_file_names_the_file_and_the_nearest_key(tmp_path: Path) -> None:
    """A bad value or a typo'd key in a grid names the grid file (as simulate --config's
    errors name theirs), and a typo'd key its nearest known one, among the many allowed."""
    g = tmp_path / "g.toml"
    g.write_text("controllers = ['mpc']\nsedes = 3\n")
    with pytest.raises(ValueError) as e:
        CampaignSpec.from_toml(g)
    assert str(e.value).startswith(f"{g}: grid: unknown key(s) sedes (did you mean seeds?);")
    g.write_text("controllers = ['mpc']\nseeds = -1\n")
    with pytest.raises(ValueError) as e:
        CampaignSpec.from_toml(g)
    assert str(e.value).startswith(f"{g}: ") and "seeds" in str(e.value) and "-1" in str(e.value)
    with pytest.raises(ValueError, match=r"guard_gian \(did you mean guard_gain\?\)"):
        StackSettings.from_dict({"mpc": {"guard_gian": 5.0}})
    with pytest.raises(ValueError, match=r"unknown key\(s\) zzz; allowed"):  # no near key
        StackSettings.from_dict({"mpc": {"zzz": 5.0}})


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[dict]]:
    tmp = tmp_path_factory.mktemp("settings")
    grid, out = _grid(tmp), tmp / "out"
    res = run_campaign(CampaignSpec.from_toml(grid), out, campaign_stack, workers=2)
    assert res.ran == 9 and all(r["status"] == "ok" for r in res.rows)
    return grid, out, load_results(out)


def test_each_run_flies_its_own_settings(flown: tuple[Path, Path, list[dict]]) -> None:
    _, _, rows = flown
    by = {(r["settings"], r["seed_index"]): r for r in rows}
    for j in range(3):
        # the defaults written out are the defaults: the same run, bit for bit
        assert by[("same", j)]["average_power_W"] == by[("default", j)]["average_power_W"]
        assert by[("psd", j)]["average_power_W"] != by[("default", j)]["average_power_W"]
    # the campaign's psd run against the same stack built by hand, the same seed
    spec_run = next(r for r in CampaignSpec.from_toml(flown[0]).runs()
                    if r.settings == "psd" and r.seed_index == 1)
    from sim.campaign import scenario_for

    sc = scenario_for(spec_run)
    st = build_stack("mpc", "ukf", sc,
                     ukf_config=UKFConfig(accel_psd_m2_s3=3.0 * UKFConfig().accel_psd_m2_s3))
    r = fly(st.controller, scenario=sc, estimator=st.estimator, seed=spec_run.seed, x0=st.x0)
    assert r.metrics.average_power_W == by[("psd", 1)]["average_power_W"]
    groups = {g["settings"]: g for g in summarize(rows)}
    assert set(groups) == {"default", "same", "psd"} and all(g["runs"] == 3
                                                             for g in groups.values())


def test_the_paired_comparison_matches_a_paired_t_test(
        flown: tuple[Path, Path, list[dict]]) -> None:
    _, _, rows = flown
    comp = {c["settings"]: c for c in compare_settings(rows)}
    assert set(comp) == {"same", "psd"}
    same = comp["same"]
    assert same["base_settings"] == "default" and same["pairs"] == 3
    assert same["power_diff_mean_W"] == 0.0 and same["power_diff_std_W"] == 0.0
    assert same["wins"] == 0
    p = {(r["settings"], r["seed_index"]): r["average_power_W"] for r in rows}
    a = np.array([p[("default", j)] for j in range(3)])
    b = np.array([p[("psd", j)] for j in range(3)])
    ci = stats.ttest_rel(b, a).confidence_interval(0.95)
    c = comp["psd"]
    assert c["pairs"] == 3 and c["wins"] == int(np.sum(b > a))
    assert math.isclose(c["power_diff_mean_W"], 0.5 * (ci.low + ci.high), rel_tol=1e-12)
    assert math.isclose(c["power_diff_ci95_W"], 0.5 * (ci.high - ci.low), rel_tol=1e-9)
    assert math.isclose(c["power_diff_rel"], np.mean(b - a) / np.mean(a), rel_tol=1e-12)
    for k in ("rope_force_abm_max", "rope_speed_max"):
        ex = {(r["settings"], r["seed_index"]): r[f"{k}_excess"] for r in rows}
        assert c[f"{k}_excess_mean"] == pytest.approx(np.mean([ex[("psd", j)]
                                                               for j in range(3)]))
        assert c[f"base_{k}_excess_mean"] == pytest.approx(np.mean([ex[("default", j)]
                                                                    for j in range(3)]))
        assert same[f"{k}_excess_mean"] == same[f"base_{k}_excess_mean"]


def test_cli_writes_the_comparison_and_refuses_changed_settings(
        flown: tuple[Path, Path, list[dict]], capsys: pytest.CaptureFixture) -> None:
    grid, out, rows = flown
    assert main(["campaign", "--grid", str(grid), "--out", str(out), "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "[same] vs [default]" in text and "the same runs" in text
    assert "[psd] vs [default]" in text
    with (out / "comparison.csv").open() as fh:
        assert [r["settings"] for r in csv.DictReader(fh)] == ["same", "psd"]
    for name in ("results.csv", "summary.csv"):  # the new column last: old columns keep place
        with (out / name).open() as fh:
            assert next(csv.reader(fh))[-1] == "settings"
    from sim.campaign import execute_run

    row = execute_run(CampaignSpec.from_toml(grid).runs()[1], campaign_stack,
                      campaign_row_extras)
    row.pop("_trace")
    assert list(row)[-1] == "settings" and any(k.startswith("x_") for k in row)
    psd = next(r for r in rows if r["settings"] == "psd")
    assert main(["campaign", "--grid", str(grid), "--out", str(out), "--rerun",
                 psd["run_id"], "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip())["reproduces_stored_row"] is True
    # the settings file changed: another campaign, refused in this folder
    (grid.parent / "psd.toml").write_text(PSD.format(psd=2.0 * UKFConfig().accel_psd_m2_s3))
    assert main(["campaign", "--grid", str(grid), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "different campaign" in err and "settings.psd.ukf" in err, err
    assert main(["campaign", "--grid", str(grid), "--out", str(out), "--rerun",
                 psd["run_id"]]) == 2  # the id is the old grid's: the message says why
    err = capsys.readouterr().err
    assert "no run" in err and "differs from the campaign" in err and "settings.psd" in err


def test_a_table_from_before_the_settings_axis_resumes(tmp_path: Path) -> None:
    spec = CampaignSpec.from_toml(GRID.split("\n[settings")[0].replace("seeds = 3",
                                                                      "seeds = 1"))
    run_campaign(spec, tmp_path, build_stack)
    table = tmp_path / "results.csv"
    with table.open() as fh:
        old = list(csv.DictReader(fh))
    with table.open("w", newline="") as fh:  # the table without its settings column
        cols = [k for k in old[0] if k != "settings"]
        w = csv.DictWriter(fh, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        w.writerows({k: r[k] for k in cols} for r in old)
    again = run_campaign(spec, tmp_path, build_stack)
    assert again.ran == 0 and again.skipped == 1
    assert summarize(again.rows)[0]["settings"] == "default"
    assert compare_settings(again.rows) == []


def test_a_factory_without_settings_is_refused_before_any_run(tmp_path: Path) -> None:
    spec = CampaignSpec.from_toml(_grid(tmp_path))
    with pytest.raises(ValueError, match="takes no keyword settings"):
        run_campaign(spec, tmp_path / "out", build_stack)
    assert not (tmp_path / "out").exists()


def test_the_reference_table_sets_the_tracking_references_speed_margin(tmp_path: Path,
                                                                       capsys) -> None:
    """``[reference] speed_margin`` in a settings document builds the MPC's reference that
    far inside the rope-speed limits, in a campaign as with ``simulate --config``; the
    campaign row's ratio is to the default reference (the tracked one harvests less)."""
    from magnus_mpc.control.reference_cache import ReferenceBackoff
    from sim.scenarios import get_scenario

    s = StackSettings.from_dict({"reference": {"speed_margin": 0.3}})
    assert s.reference_speed_margin == 0.3
    cfg = tmp_path / "ref.toml"
    s.to_toml(cfg)
    assert StackSettings.from_toml(cfg) == s
    sc = get_scenario("turbulent-10")
    st = campaign_stack("mpc", "truth", sc, settings=s)
    own = build_stack("mpc", "truth", sc, reference_speed_margin=0.3)
    assert st.reference.average_power_W == own.reference.average_power_W
    assert st.nominal_reference.average_power_W == build_stack(
        "mpc", "truth", sc).reference.average_power_W
    assert ReferenceBackoff().v_r != 0.3
    assert campaign_stack("baseline", "truth", sc, settings=s).reference is None
    for doc, words in (({"reference": {"speed_margin": 3.0}}, ["reference.speed_margin", "3.0",
                                                               "[0, 2]"]),
                       ({"reference": {"margin": 0.3}}, ["margin", "speed_margin"])):
        with pytest.raises(ValueError) as e:
            StackSettings.from_dict(doc, "x.toml")
        assert all(w in str(e.value) for w in words), str(e.value)
    # a campaign run: tracks the 0.3 m/s reference, its ratio is to the default one
    from sim.campaign import execute_run

    g = tmp_path / "grid.toml"
    g.write_text('entropy = 7\ncontrollers = ["mpc"]\nestimators = ["truth"]\n'
                 'scenarios = ["turbulent-10"]\nseeds = 1\nduration_s = 2.0\n'
                 '[settings.m.reference]\nspeed_margin = 0.3\n')
    row = execute_run(CampaignSpec.from_toml(g).runs()[0], campaign_stack)
    assert row["status"] == "ok", row.get("error")
    assert row["reference_average_power_W"] == st.nominal_reference.average_power_W
    # simulate --config: the file's margin is the flag's; a disagreeing flag is refused
    assert main(["simulate", "--controller", "mpc", "--estimator", "truth", "--scenario",
                 "turbulent-10", "--duration", "2", "--config", str(cfg), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reference_average_power_W"] == own.reference.average_power_W
    assert out["nominal_reference_average_power_W"] == st.nominal_reference.average_power_W
    assert main(["simulate", "--controller", "mpc", "--estimator", "truth", "--scenario",
                 "turbulent-10", "--duration", "2", "--config", str(cfg),
                 "--reference-speed-margin", "0.4"]) == 2
    assert "disagree" in capsys.readouterr().err
