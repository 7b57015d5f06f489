"""robustdrl.field and ``robustdrl protocol``: the studies' agents named by their cells, the resumable
grids, the table's numbers on a constructed results folder, the one-line refusals."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import robustdrl.protocol
from robustdrl import field
from robustdrl.cli import run
from robustdrl.envs.params import UNCERTAINTY_SETS
from robustdrl.errors import InvalidInputError
from robustdrl.experiments.spec import AlgoSpec, EvaluationSpec, Experiment

ROOT = Path(__file__).resolve().parents[1]
LABELS = ("TD3", "TQC α = 2", "M2TD3")  # M2TD3: in the table, not in the experiment


def test_the_field_sets_are_the_named_sets_of_the_studies_envs():
    assert list(field.FIELD_SETS) == [n for n, s in UNCERTAINTY_SETS.items() if s.env in field.STUDIES]
    for set_name, pairs in field.HEADLINES.items():  # every headline pair names agents of the set's table
        agents = field.check_set(set_name).agents
        assert all(x in agents and y in agents for x, y in pairs)
    assert field.family_name("hopper-1d", "worst case") == "hopper-1d worst case: none named"


def test_agent_slugs_are_the_stored_file_names():
    assert field.agent_slug("TQC α = 2 + DR") == "tqc-a2-dr"
    assert field.agent_slug("TQC α = 0.5") == "tqc-a0-5"
    assert field.agent_slug("TD3 + DR") == "td3-dr"


@pytest.mark.skipif(not (ROOT / "results" / "hopper-cpu" / "experiment.json").is_file(), reason="no hopper sweep")
def test_the_hopper_agents_are_named_by_their_cells():
    agents = field.study_agents(field.STUDIES["Hopper"], ROOT / "results")
    assert list(dict.fromkeys(a.label for a in agents)) == list(field.FIELD_AGENTS)
    by_key = {(a.label, a.seed): a for a in agents}
    dr = by_key[("TD3 + DR", 1)]
    assert dr.cell.cell_id == "Hopper-v5__td3__dr-hopper-2d__a0__none__s1"
    assert dr.pretrained == "hopper/td3-dr-s1" and dr.trained_over == "hopper-2d"
    assert field.recorded(str(dr.folder), ROOT / "results") == "results/hopper-cpu/cells/" + dr.cell.cell_id
    assert by_key[("M2TD3", 0)].trained_over == "hopper-2d" and by_key[("SAC", 0)].trained_over == ""
    assert by_key[("TQC α = 2 + DR", 0)].pretrained == "hopper/tqc-a2-dr-s0"


# ----------------------------------------------------------------------------------------------
# A constructed study: TD3 and TQC α = 2, seeds 0 and 1, "trained" (their cell folders hold a
# model), evaluated by a stand-in of evaluate_on_set on hopper-2d's 10 × 10 grid
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def study(tmp_path, monkeypatch):
    """A results folder with a sweep of four finished cells and the stand-in evaluation; the list
    of the policies it evaluated."""
    experiment = Experiment(
        "fieldtest", "", ("Hopper-v5",),
        (AlgoSpec("td3", "td3-default", None, (0.0,), ("none",), 1000, (0, 1), uses_risk=False),
         AlgoSpec("tqc", "tqc-default", None, (2.0,), ("both",), 1000, (0, 1))),
        EvaluationSpec("mass_scale", (1.0,)), source="constructed")
    sweep = tmp_path / "results" / "fieldtest-sweep"
    for cell in experiment.cells():
        folder = sweep / "cells" / cell.cell_id
        folder.mkdir(parents=True)
        (folder / "model.safetensors").write_bytes(b"")
        (folder / "complete.json").write_text("{}")
    (sweep / "experiment.json").write_text(json.dumps(experiment.to_json()))
    monkeypatch.setitem(field.STUDIES, "Hopper", field.Study("fieldtest", None, "fieldtest-sweep", LABELS))
    calls: list[str] = []

    def evaluate(policy, set_name, points=10, episodes=30, seed=0, loop="gymnasium", workers=1):
        calls.append(Path(policy).name)
        algo = "td3" if "__td3__" in policy else "tqc"
        seed_ = int(policy.rsplit("__s", 1)[1])
        grid = UNCERTAINTY_SETS[set_name].grid(points)
        (x, xs), (y, ys) = grid.items()
        base = {"td3": 100.0, "tqc": 200.0}[algo] + 10 * seed_
        rows = [{"env": "Hopper-v5", "algo": algo, "alpha": 0.0 if algo == "td3" else 2.0,
                 "penalize": "none" if algo == "td3" else "both", "seed": seed_, "param": f"{x},{y}", x: a, y: b,
                 "episode": e, "return": base - 50 if (i, j) == (0, 0) else base, "length": 10, "risk": "mean_std"}
                for i, a in enumerate(xs) for j, b in enumerate(ys) for e in range(episodes)]
        return pd.DataFrame(rows)

    monkeypatch.setattr(robustdrl.protocol, "evaluate_on_set", evaluate)
    return tmp_path, calls


def protocol(tmp_path, **options):
    return field.run_field_protocol("hopper-2d", tmp_path / "results", tmp_path / "out", episodes=2, seeds=(0, 1),
                                    log=lambda message: None, **options)


def test_the_table_of_a_constructed_study(study):
    tmp_path, calls = study
    text = protocol(tmp_path)
    assert sorted(calls) == [f"Hopper-v5__{cell}__s{seed}" for cell in ("td3__td3-default__a0__none", "tqc__tqc-default__a2__both")
                             for seed in (0, 1)]
    summary = pd.read_csv(tmp_path / "out" / "hopper-2d.csv").set_index("agent")
    # Worst point base − 50 at every seed (both folds agree), average base − 0.5; 2 seeds: the IQM is
    # the mean and the interval the seeds' range.
    assert list(summary.index) == ["TD3", "TQC α = 2"]
    np.testing.assert_allclose(summary.loc["TD3", ["worst", "worst_low", "worst_high"]], [55, 50, 60])
    np.testing.assert_allclose(summary.loc["TD3", ["average", "average_low", "average_high"]], [104.5, 99.5, 109.5])
    np.testing.assert_allclose(summary.loc["TQC α = 2", ["worst", "worst_in_sample", "average"]], [155, 155, 204.5])
    assert "| TD3 | 2 | 55.0 [50.0, 60.0] range | 55.0 [50.0, 60.0] range | 104.5 [99.5, 109.5] range |" in text
    assert "| TQC α = 2 | 2 | 155.0 [150.0, 160.0] range |" in text
    assert "pending, not yet trained or evaluated: TQC α = 2 + DR against M2TD3" in text
    assert (tmp_path / "results" / "field_protocol" / "hopper-2d" / "table.md").read_text() == text
    assert (tmp_path / "out" / "hopper-2d_heatmap.png").stat().st_size > 0
    seeds = pd.read_csv(tmp_path / "out" / "hopper-2d_seeds.csv")
    assert list(zip(seeds["agent"], seeds["seed"], seeds["worst"], strict=True)) == [
        ("TD3", 0, 50), ("TD3", 1, 60), ("TQC α = 2", 0, 150), ("TQC α = 2", 1, 160)]
    grid = pd.read_csv(tmp_path / "results" / "field_protocol" / "hopper-2d" / "td3-s1.csv.gz")
    assert set(grid["source"]) == {"results/fieldtest-sweep/cells/Hopper-v5__td3__td3-default__a0__none__s1"}
    assert set(grid["agent"]) == {"TD3"} and len(grid) == 200


def test_a_rerun_evaluates_only_what_is_missing(study):
    tmp_path, calls = study
    protocol(tmp_path)
    assert len(calls) == 4
    grids = tmp_path / "results" / "field_protocol" / "hopper-2d"
    kept = (grids / "td3-s0.csv.gz").read_bytes()
    (grids / "tqc-a2-s1.csv.gz").unlink()
    calls.clear()
    protocol(tmp_path)
    assert calls == ["Hopper-v5__tqc__tqc-default__a2__both__s1"]
    assert (grids / "td3-s0.csv.gz").read_bytes() == kept
    calls.clear()
    protocol(tmp_path, table_only=True)
    assert calls == []


def test_an_interrupted_run_keeps_its_finished_grids(study, monkeypatch):
    tmp_path, calls = study
    evaluate = robustdrl.protocol.evaluate_on_set

    def interrupted(policy, *args, **kwargs):
        if len(calls) == 2:
            raise KeyboardInterrupt
        return evaluate(policy, *args, **kwargs)

    monkeypatch.setattr(robustdrl.protocol, "evaluate_on_set", interrupted)
    with pytest.raises(KeyboardInterrupt):
        protocol(tmp_path)
    grids = tmp_path / "results" / "field_protocol" / "hopper-2d"
    assert sorted(p.name for p in grids.iterdir()) == ["td3-s0.csv.gz", "td3-s1.csv.gz"]  # no partial file
    monkeypatch.setattr(robustdrl.protocol, "evaluate_on_set", evaluate)
    calls.clear()
    protocol(tmp_path)
    assert sorted(calls) == ["Hopper-v5__tqc__tqc-default__a2__both__s0", "Hopper-v5__tqc__tqc-default__a2__both__s1"]
    with gzip.open(grids / "tqc-a2-s0.csv.gz", "rt") as handle:
        assert handle.readline().startswith("agent,env,algo,alpha,penalize,seed,param,")


def test_the_tables_go_into_the_page_between_their_markers(study):
    tmp_path, _ = study
    page = tmp_path / "out.md"  # beside --out: the default page
    key = "results/field_protocol/hopper-2d/table.md"
    page.write_text(f"# Page\n\n<!-- BEGIN {key} (generated by an older tool) -->\nold\n<!-- END {key} -->\n\nafter\n")
    text = protocol(tmp_path)
    assert page.read_text() == (f"# Page\n\n<!-- BEGIN {key} (generated by robustdrl protocol) -->\n\n{text.strip()}\n\n"
                                f"<!-- END {key} -->\n\nafter\n")


def test_bad_input_is_refused_in_one_line(tmp_path):
    with pytest.raises(InvalidInputError, match="unknown set 'hopper-9d'; the field's sets: invertedpendulum-1d, invertedpendulum-2d, hopper-1d, ") as info:
        field.run_field_protocol("hopper-9d", tmp_path, tmp_path / "out")
    assert "\n" not in str(info.value) and "pendulum-2d" in str(info.value)
    with pytest.raises(InvalidInputError, match="results folder .* does not exist"):
        field.run_field_protocol("hopper-2d", tmp_path / "missing", tmp_path / "out")
    with pytest.raises(InvalidInputError, match="no grids under"):
        field.run_field_protocol("hopper-2d", tmp_path, tmp_path / "out", table_only=True)
    with pytest.raises(InvalidInputError, match="no agent 'PPO' in the hopper-2d table"):
        field.run_field_protocol("hopper-2d", tmp_path, tmp_path / "out", only=["PPO"])
    with pytest.raises(InvalidInputError, match="episodes"):
        field.run_field_protocol("hopper-2d", tmp_path, tmp_path / "out", episodes=1)


@pytest.mark.parametrize("args, needle", [
    (["hopper-9d"], "unknown set 'hopper-9d'"),
    (["hopper-2d", "--results", "MISSING"], "does not exist"),
    (["hopper-2d", "--results", "RESULTS", "--table-only"], "no grids under"),
    (["walker2d-3d", "--results", "RESULTS", "--search", "--table-only"], "no searches under"),
    (["hopper-2d", "--results", "RESULTS", "--seeds", "0,x"], "--seeds expects non-negative integers"),
])
def test_the_command_exits_2_with_one_line(tmp_path, capsys, args, needle):
    args = [str(tmp_path / a) if a in ("MISSING", "RESULTS") else a for a in args]
    (tmp_path / "RESULTS").mkdir()
    assert run(["protocol", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err and err.count("\n") == 1


def test_the_help_lists_the_sets(capsys):
    assert run(["protocol", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "hopper-2d, hopper-3d" in out and "pendulum-2d" in out and "--table-only" in out


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "results" / "field_protocol" / "hopper-2d").is_dir(), reason="no stored grids")
def test_the_stored_hopper_grids_give_the_shipped_tables(tmp_path):
    shutil.copytree(ROOT / "results" / "field_protocol" / "hopper-2d", tmp_path / "results" / "field_protocol" / "hopper-2d")
    (tmp_path / "results" / "field_protocol" / "hopper-2d" / "table.md").unlink()
    field.run_field_protocol("hopper-2d", tmp_path / "results", tmp_path / "out", table_only=True)
    assert ((tmp_path / "results" / "field_protocol" / "hopper-2d" / "table.md").read_bytes()
            == (ROOT / "results" / "field_protocol" / "hopper-2d" / "table.md").read_bytes())
    for name in ("hopper-2d.csv", "hopper-2d_seeds.csv", "hopper-2d_verdicts.csv"):
        assert (tmp_path / "out" / name).read_bytes() == (ROOT / "docs" / "results" / "field_protocol" / name).read_bytes()
