"""`robustdrl report`: figures and tables from a synthetic sweep folder, numbers recomputed here."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from robustdrl.cli import run
from robustdrl.errors import InvalidInputError
from robustdrl.report import fmt, iqm_ci, make_report

VALUES = (0.5, 1.0, 1.5, 2.0)
SEEDS = (0, 1, 2)
EPISODES = 2
# (algo, alpha, penalize): QR-DQN at α = 0 and 1, its ablation variants at α = 1, and PPO (no α).
CURVES = [("qrdqn", 0.0, "both"), ("qrdqn", 1.0, "both"), ("qrdqn", 1.0, "train"), ("qrdqn", 1.0, "test"),
          ("ppo", 0.0, "none")]
COLUMNS = ["env", "algo", "alpha", "penalize", "seed", "param", "value", "episode", "return", "length", "cell_id"]


def cell_id(algo, alpha, penalize, seed):
    return f"CartPole-v1__{algo}__cartpole__a{alpha:g}__{penalize}__s{seed}"


def fake_return(algo, alpha, penalize, seed, value, episode):
    """Deterministic and different per seed/episode, with a robustness shape that depends on α."""
    drop = {"qrdqn": 300.0 / (1.0 + alpha), "ppo": 250.0}[algo] * abs(value - 1.0)
    return 480.0 - drop + 7.0 * seed - 3.0 * episode + (5.0 if penalize == "train" else 0.0) + 11.0 * (seed == 2) * value


def write_sweep(root):
    folder = root / "results" / "demo"
    rows = []
    for algo, alpha, penalize in CURVES:
        for seed in SEEDS:
            cid = cell_id(algo, alpha, penalize, seed)
            for value in VALUES:
                for episode in range(EPISODES):
                    rows.append({"env": "CartPole-v1", "algo": algo, "alpha": alpha, "penalize": penalize, "seed": seed,
                                 "param": "pole_length", "value": value, "episode": episode,
                                 "return": fake_return(algo, alpha, penalize, seed, value, episode), "length": 500,
                                 "cell_id": cid})
            cell = folder / "cells" / cid
            cell.mkdir(parents=True)
            (cell / "config.json").write_text(json.dumps({"algo": algo, "env_id": "CartPole-v1", "alpha": alpha,
                                                          "penalize": penalize, "seed": seed}))
            steps = np.arange(1, 41) * 250
            pd.DataFrame({"step": steps, "episode": np.arange(40), "episode_return": np.minimum(500, steps / 20 + seed),
                          "episode_length": 100, "loss": 0.1, "exploration": 0.05, "time": 1.0}).to_csv(cell / "metrics.csv", index=False)
    pd.DataFrame(rows, columns=COLUMNS).to_csv(folder / "results.csv", index=False)
    (folder / "experiment.json").write_text(json.dumps({"name": "demo", "description": "A synthetic sweep."}))
    return folder


@pytest.fixture
def sweep(tmp_path):
    return write_sweep(tmp_path)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """One report for the read-only tests: rendering ten figures is most of this file's run time."""
    folder = write_sweep(tmp_path_factory.mktemp("sweep"))
    return folder, make_report(folder)


def expected_per_seed(algo, alpha, penalize):
    """Independent recomputation per seed: the mean over episodes at each value; the worst value
    chosen on episode 0 and scored on episode 1 and the other way round (fresh), and in-sample."""
    per_seed = {"nominal": [], "worst": [], "worst_in_sample": [], "grid_mean": []}
    for seed in SEEDS:
        by_episode = np.array([[fake_return(algo, alpha, penalize, seed, v, e) for v in VALUES] for e in range(EPISODES)])
        curve = by_episode.mean(axis=0)
        per_seed["nominal"].append(curve[VALUES.index(1.0)])
        per_seed["worst"].append((by_episode[1, np.argmin(by_episode[0])] + by_episode[0, np.argmin(by_episode[1])]) / 2)
        per_seed["worst_in_sample"].append(min(curve))
        per_seed["grid_mean"].append(np.mean(curve))
    return {name: np.array(xs) for name, xs in per_seed.items()}


def expected_stats(algo, alpha, penalize):
    """IQM over seeds (3 seeds: the mean) with the seeds' range, the interval printed below 5 seeds."""
    out = {}
    for name, xs in expected_per_seed(algo, alpha, penalize).items():
        out[name] = (stats.trim_mean(xs, 0.25), xs.min(), xs.max())
    return out


def test_report_writes_every_file(report):
    sweep, out = report
    assert out == sweep / "report"
    for stem in ("robustness", "robustness_normalized", "mean_performance", "ablation", "training_curves"):
        assert (out / f"{stem}.png").read_bytes().startswith(b"\x89PNG")
        assert (out / f"{stem}.pdf").read_bytes().startswith(b"%PDF")
        assert (out / f"{stem}.png").stat().st_size > 10_000
    assert {p.name for p in out.iterdir() if p.name.startswith(".")} == set()  # no temporary files left
    text = (out / "report.md").read_text()
    assert text.startswith("# Report: demo") and "A synthetic sweep." in text
    for figure in ("robustness.png", "ablation.png", "training_curves.png", "mean_performance.png"):
        assert f"]({figure})" in text


def test_table_numbers_match_an_independent_computation(report):
    out = report[1]
    summary = pd.read_csv(out / "summary.csv")
    text = (out / "report.md").read_text()
    assert len(summary) == len(CURVES)
    for algo, alpha, penalize in CURVES:
        row = summary[(summary["algo"] == algo) & (summary["alpha"] == alpha) & (summary["penalize"] == penalize)]
        assert len(row) == 1
        row = row.iloc[0]
        assert row["seeds"] == 3 and row["nominal_value"] == 1.0
        for name, (centre, low, high) in expected_stats(algo, alpha, penalize).items():
            assert row[f"{name}_iqm"] == pytest.approx(centre, rel=1e-12)
            assert row[f"{name}_low"] == pytest.approx(low, rel=1e-12)
            assert row[f"{name}_high"] == pytest.approx(high, rel=1e-12)
            assert row["interval"] == "range"
            assert f"{fmt(centre)} [{fmt(low)}, {fmt(high)}] range" in text
    per_seed = pd.read_csv(out / "per_seed.csv")
    assert len(per_seed) == len(CURVES) * len(SEEDS)


def test_verdicts_test_every_alpha_against_alpha_zero_and_the_baseline(report):
    from robustdrl.compare import permutation_p

    text = (report[1] / "report.md").read_text()
    lines = text.splitlines()
    heads = [i for i, line in enumerate(lines) if line.startswith("- **CartPole-v1, pole_length, worst case: each penalised qrdqn")]
    assert len(heads) == 2  # against α = 0, and against ppo
    # α = 1 with the penalty in both phases, in training only and at test only: three comparisons each.
    assert "against qrdqn α = 0** (3 comparisons" in lines[heads[0]] and "against ppo** (3 comparisons" in lines[heads[1]]
    sentence = next(line for line in lines[heads[0] + 1:heads[0] + 4] if "qrdqn α = 1 and" in line)
    x, y = expected_per_seed("qrdqn", 1.0, "both")["worst"], expected_per_seed("qrdqn", 0.0, "both")["worst"]
    assert f"permutation p = {permutation_p(x, y):.3f}" in sentence
    assert "not distinguished with 3 seeds" in sentence  # 3 seeds: p >= 0.1, nothing resolved
    assert f"{x.mean() - y.mean():+.1f}" in sentence and "under 95% coverage at 3 seeds" in sentence
    verdicts = pd.read_csv(report[1] / "verdicts.csv")
    assert len(verdicts) == 6 and set(verdicts["verdict"]) == {"not distinguished with 3 seeds"}
    ablation = [line for line in text.splitlines() if line.startswith("- CartPole-v1, pole_length: train ")]
    assert len(ablation) == 1 and "; test " in ablation[0] and "; both " in ablation[0] and "; α = 0 " in ablation[0]


def test_cli_with_out_and_a_cell_without_metrics(sweep, tmp_path, capsys):
    (sweep / "cells" / cell_id("ppo", 0.0, "none", 1) / "metrics.csv").unlink()
    target = tmp_path / "elsewhere"
    assert run(["report", str(sweep), "--out", str(target)]) == 0
    assert (target / "report.md").is_file() and not (sweep / "report").exists()
    assert "report.md" in capsys.readouterr().out
    text = (target / "report.md").read_text()
    assert "leave out 1 cell(s)" in text and cell_id("ppo", 0.0, "none", 1) in text
    assert (target / "training_curves.png").is_file()


def test_bad_inputs(tmp_path, sweep, capsys):
    with pytest.raises(InvalidInputError, match="does not exist"):
        make_report(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InvalidInputError, match="no results.csv"):
        make_report(empty)
    table = pd.read_csv(sweep / "results.csv")
    table.drop(columns=["seed"]).to_csv(sweep / "results.csv", index=False)
    with pytest.raises(InvalidInputError, match="lacks column.*seed"):
        make_report(sweep)
    table.drop(columns=["return"]).to_csv(sweep / "results.csv", index=False)
    with pytest.raises(InvalidInputError, match="lacks column.*return"):
        make_report(sweep)
    table.iloc[:0].to_csv(sweep / "results.csv", index=False)
    with pytest.raises(InvalidInputError, match="no rows"):
        make_report(sweep)
    assert not (sweep / "report").exists()
    assert run(["report", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_iqm_ci_trims_and_handles_degenerate_seeds():
    xs = np.array([0.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 1000.0])
    centre, low, high = iqm_ci(xs)
    assert centre == pytest.approx(np.mean([11.0, 12.0, 13.0, 14.0]))
    assert low <= centre <= high
    assert iqm_ci(np.array([500.0, 500.0, 500.0])) == (500.0, 500.0, 500.0)
    single = iqm_ci(np.array([3.0]))
    assert single[0] == 3.0 and np.isnan(single[1]) and np.isnan(single[2])


def test_search_table_keeps_a_randomised_agent_apart_from_its_fixed_physics_namesake(tmp_path):
    from robustdrl.report import search_lines

    base = {"env": "CartPole-v1", "algo": "qrdqn", "alpha": 0.0, "penalize": "both", "set": "cartpole-2d",
            "episodes": 10, "grid_points": 4, "fresh_episodes": 100, "fresh_ci_low": 0.0, "fresh_ci_high": 1.0,
            "grid_fresh_ci_low": 0.0, "grid_fresh_ci_high": 1.0, "risk": "mean_std"}
    rows = [{**base, "seed": seed, "fresh_mean": 100.0 + 400 * bool(dr), "grid_fresh_mean": 100.0 + 400 * bool(dr),
             "randomize": dr} for seed in (0, 1) for dr in ("", "pole_length=0.5:2")]
    pd.DataFrame(rows).to_csv(tmp_path / "search.csv", index=False)
    table = [line for line in search_lines(tmp_path) if line.startswith("| CartPole")]
    assert len(table) == 2
    assert any("qrdqn + DR pole_length=0.5:2" in line and "500" in line for line in table)
    assert any("| qrdqn |" in line and "100" in line for line in table)


def test_every_alpha_is_compared_with_alpha_zero_under_holm():
    from robustdrl.report import verdict_families

    keys = {"env": "CartPole-v1", "param": "pole_length", "algo": "qrdqn", "risk": "mean_std", "penalize": "both",
            "randomize": ""}
    seeds = pd.DataFrame([{**keys, "alpha": a, "seed": s, "worst": w + s} for a, w in ((0.0, 100.0), (1.0, 150.0), (3.0, 180.0))
                          for s in range(6)])
    summary = seeds.groupby(list(keys) + ["alpha"], as_index=False).size()
    (env, family), = verdict_families(seeds, summary, set())
    assert env == "CartPole-v1" and family.size == 2  # α = 1 and α = 3, neither picked first
    assert [c.x for c in family.comparisons] == ["qrdqn α = 1", "qrdqn α = 3"]
    # Exact p at 6 vs 6: of the C(12, 6) = 924 splits, the observed one and the split that swaps the
    # two agents' outermost seeds give the same IQM difference (the IQM trims those seeds), in each
    # tail: p = 2 * 2 / 924, then Holm over 2.
    np.testing.assert_allclose(family.adjusted, [2 * 4 / 924, 2 * 4 / 924])
    assert [row["verdict"] for row in family.rows()] == ["better", "better"]


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_quick_and_named_tiers_say_how_they_depart_from_the_paper():
    from robustdrl.experiments import load_experiment
    from robustdrl.report import _tier_description

    quick = load_experiment("cartpole", quick=True).to_json()
    assert "2 of 5 seeds" in _tier_description(quick)
    assert "150k steps" in _tier_description(load_experiment("hopper", tier="cpu").to_json())
    assert _tier_description(load_experiment("cartpole").to_json()) == ""  # the full study departs from nothing
    # Results of an older version of the tier are not described by today's file.
    assert _tier_description({**quick, "cells": quick["cells"][:-1]}) == ""


def test_the_field_protocol_section_on_a_constructed_set_table(tmp_path):
    # Per agent, every seed's mean return at the 2 × 2 grid's points is base + (0, 1, 2, 5): worst
    # = base, average = base + 2. Bases: TD3 100, M2TD3 300, TQC α = 2 + DR 240, SAC 50 (three
    # seeds each, all alike, so the IQM is the value and the CI collapses onto it).
    from robustdrl.report import agent_label, set_protocol

    agents = [("td3", 0.0, "none", "", 100.0), ("m2td3", 0.0, "none", "", 300.0),
              ("tqc", 2.0, "both", "mass=0.5:2 pendulum_length=0.5:2", 240.0), ("sac", 0.0, "none", "", 50.0)]
    rows = []
    for algo, alpha, penalize, randomize, base in agents:
        for seed in range(3):
            for (x, y), offset in zip([(0.5, 0.5), (0.5, 2.0), (2.0, 0.5), (2.0, 2.0)], [0, 1, 2, 5], strict=True):
                for episode, noise in enumerate((-3.0, 3.0)):
                    rows.append({"env": "Pendulum-v1", "algo": algo, "alpha": alpha, "penalize": penalize,
                                 "randomize": randomize, "seed": seed, "param": "mass,pendulum_length", "mass": x,
                                 "pendulum_length": y, "episode": episode, "return": base + offset + noise})
    pd.DataFrame(rows).to_csv(tmp_path / "set_results.csv", index=False)
    summary, lines = set_protocol(tmp_path)
    table = summary.set_index("agent")
    assert list(table.index) == ["M2TD3", "SAC", "TD3", "TQC α = 2 + DR"]
    np.testing.assert_allclose(table["worst"], [300.0, 50.0, 100.0, 240.0])  # fresh: -3 and +3 average out
    np.testing.assert_allclose(table["average"], [302.0, 52.0, 102.0, 242.0])
    np.testing.assert_allclose(table["worst_normalized"], [1.0, -0.25, 0.0, 0.7])
    assert set(table["reference"]) == {"M2TD3"} and set(table["seeds"]) == {3}
    text = "\n".join(lines)
    assert "| TQC α = 2 + DR | 3 | 240.0 [240.0, 240.0] range | 240.0 [240.0, 240.0] range | 242.0 [242.0, 242.0] range | 0.70 [0.70, 0.70] | 0.70 [0.70, 0.70] |" in text
    assert "2 points per dimension, 2 episodes per point" in text and "mass=0.5:2 pendulum_length=0.5:2" in text
    # Without M2TD3 (and without TD3 + DR) there is nothing to normalise against.
    pd.DataFrame([r for r in rows if r["algo"] != "m2td3"]).to_csv(tmp_path / "set_results.csv", index=False)
    summary, lines = set_protocol(tmp_path)
    assert "worst_normalized" not in summary and "normalised" not in "\n".join(lines)
    assert agent_label("qrdqn", 1.0, "mean_std", "test", "", set()) == "QR-DQN α = 1 (penalize test)"
