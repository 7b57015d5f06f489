"""The field's protocol: the set's grid (10 per dimension, both ends), worst case and average per
seed, normalised scores on a constructed table, the grid split between processes."""

import itertools

import numpy as np
import pandas as pd
import pytest

from robustdrl.envs.params import UNCERTAINTY_SETS
from robustdrl.errors import InvalidInputError
from robustdrl.protocol import (
    evaluate_on_set,
    grid_scores,
    normalized_score,
    normalized_table,
    protocol_grid,
    seed_summary,
)


@pytest.mark.parametrize("name", ["hopper-1d", "hopper-2d", "hopper-3d", "walker2d-2d", "halfcheetah-2d", "cartpole-2d"])
def test_the_grid_has_ten_points_per_dimension_with_both_ends(name):
    chosen = UNCERTAINTY_SETS[name]
    points = protocol_grid(name)
    assert len(points) == 10 ** len(chosen.bounds)
    assert len({tuple(sorted(p.items())) for p in points}) == len(points)
    for parameter, low, high in chosen.bounds:
        values = sorted({p[parameter] for p in points})
        assert len(values) == 10 and values[0] == low and values[-1] == high  # linspace, not arange
        np.testing.assert_allclose(values, np.linspace(low, high, 10), rtol=1e-11)
    assert len(protocol_grid(name, points=3)) == 3 ** len(chosen.bounds)


def test_worst_case_and_average_per_seed():
    # Agent "a", seed 0: means 1, 2, 3, 6 at the four points (two episodes each); seed 1 shifted by 10.
    rows = []
    for seed, shift in ((0, 0.0), (1, 10.0)):
        for (x, y), mean in zip(itertools.product([0.1, 3.0], [0.5, 2.0]), [1.0, 2.0, 3.0, 6.0], strict=True):
            for episode, noise in enumerate((-1.0, 1.0)):
                rows.append({"agent": "a", "seed": seed, "param": "x,y", "x": x, "y": y, "episode": episode,
                             "return": mean + shift + noise})
    scores = grid_scores(pd.DataFrame(rows)).set_index("seed")
    assert scores.loc[0, "worst"] == 1.0 and scores.loc[0, "average"] == 3.0 and scores.loc[0, "points"] == 4
    assert scores.loc[1, "worst"] == 11.0 and scores.loc[1, "average"] == 13.0


def test_normalized_scores_on_a_constructed_table():
    summary = pd.DataFrame({"agent": ["TD3", "M2TD3", "DR", "worse"], "worst": [100.0, 300.0, 240.0, 50.0],
                            "average": [1000.0, 800.0, 1200.0, 1000.0]})
    scored = normalized_table(summary, "TD3", "M2TD3").set_index("agent")
    np.testing.assert_allclose(scored["worst_normalized"], [0.0, 1.0, 0.7, -0.25])
    # The reference below the baseline: |v_ref − v_TD3| keeps the sign of "better than TD3".
    np.testing.assert_allclose(scored["average_normalized"], [0.0, -1.0, 1.0, 0.0])
    assert np.isnan(normalized_score(5.0, 2.0, 2.0))
    with pytest.raises(InvalidInputError, match="'M2TD3' row"):
        normalized_table(summary[summary["agent"] != "M2TD3"], "TD3", "M2TD3")


def test_seed_summary_is_over_seeds():
    scores = pd.DataFrame({"agent": ["a"] * 5 + ["b"] * 5, "worst": [0, 10, 20, 30, 40, 5, 5, 5, 5, 5.0],
                           "average": np.arange(10.0)})
    table = seed_summary(scores).set_index("agent")
    assert table.loc["a", "seeds"] == 5 and table.loc["b", "worst"] == 5.0
    assert table.loc["a", "worst_ci_low"] < 20.0 < table.loc["a", "worst_ci_high"]
    alone = seed_summary(scores[scores["agent"] == "a"]).set_index("agent")
    pd.testing.assert_series_equal(alone.loc["a"], table.loc["a"])  # a row does not depend on the others


@pytest.mark.slow  # two child processes: the second tier
def test_the_grid_split_between_processes_gives_the_same_episodes(tmp_path):
    from robustdrl import QRDQN

    QRDQN("CartPole-v1", seed=0, config="cartpole").save(tmp_path / "run")  # an untrained agent will do
    one = evaluate_on_set(str(tmp_path / "run"), "cartpole-2d", points=3, episodes=2)
    two = evaluate_on_set(str(tmp_path / "run"), "cartpole-2d", points=3, episodes=2, workers=2)
    assert len(one) == 3 * 3 * 2
    pd.testing.assert_frame_equal(one, two)
    with pytest.raises(InvalidInputError, match="workers"):
        evaluate_on_set(str(tmp_path / "run"), "cartpole-2d", workers=0)
    with pytest.raises(InvalidInputError, match="hopper-2d"):
        evaluate_on_set(str(tmp_path / "run"), "hopper-2d")


def test_the_table_says_where_the_normalised_scores_unit_is_within_noise():
    from robustdrl.protocol import summary_markdown, unresolved_scales

    summary = pd.DataFrame({"agent": ["TD3", "M2TD3"], "seeds": [3, 3],
                            "worst": [100.0, 300.0], "worst_ci_low": [90.0, 280.0], "worst_ci_high": [110.0, 320.0],
                            "average": [500.0, 520.0], "average_ci_low": [400.0, 450.0],
                            "average_ci_high": [600.0, 650.0]})
    scored = normalized_table(summary, "TD3", "M2TD3")
    assert unresolved_scales(scored, "TD3", "M2TD3") == ["average"]
    text = "\n".join(summary_markdown(scored, "M2TD3", 10, 30))
    assert "| M2TD3 | 3 | 300.0 [280.0, 320.0] | 520.0 [450.0, 650.0] | 1.00 | 1.00 |" in text
    assert "CIs overlap on the average:" in text and "worst case and" not in text
    apart = scored.assign(average_ci_low=[400.0, 610.0], average_ci_high=[600.0, 700.0])
    assert unresolved_scales(apart, "TD3", "M2TD3") == []
    assert "overlap" not in "\n".join(summary_markdown(apart, "M2TD3", 10, 30))
