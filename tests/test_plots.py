"""Robustness figures: reading result files, drawing PNG/PDF atomically, and the plot command."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from robustdrl.cli import run
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import RESULT_COLUMNS
from robustdrl.plots import plot_robustness, read_results


def results_table(algo="qrdqn", alpha=1.0, env="CartPole-v1", param="pole_length", values=(0.5, 1.0, 1.5, 2.0), episodes=4):
    rng = np.random.default_rng(0)
    rows = [{"env": env, "algo": algo, "alpha": alpha, "penalize": "both", "seed": 0, "param": param, "value": value,
             "episode": i, "return": float(500 - 200 * abs(value - 1.0) + rng.normal(0, 20)), "length": 500}
            for value in values for i in range(episodes)]
    return pd.DataFrame(rows, columns=RESULT_COLUMNS)


@pytest.fixture
def two_files(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    results_table(alpha=0.0).to_csv(a, index=False)
    results_table(alpha=1.0).to_csv(b, index=False)
    return a, b


def test_read_results_concatenates_and_records_the_source(two_files):
    table = read_results(list(two_files))
    assert len(table) == 32 and sorted(table["alpha"].unique()) == [0.0, 1.0]
    assert set(table["source"]) == {str(p) for p in two_files}
    assert len(read_results(two_files[0])) == 16


@pytest.mark.parametrize("extension, magic", [(".png", b"\x89PNG"), (".pdf", b"%PDF")])
def test_plot_writes_png_or_pdf(two_files, tmp_path, extension, magic):
    out = tmp_path / "figs" / f"robustness{extension}"
    assert plot_robustness(read_results(list(two_files)), out) == out
    assert out.read_bytes().startswith(magic)
    assert [p.name for p in out.parent.iterdir()] == [out.name]  # no temporary file left behind


def test_plot_normalized_and_several_panels(tmp_path):
    table = pd.concat([
        results_table(),
        results_table(env="Hopper-v5", param="mass_scale", values=(0.5, 1.0, 2.0)),
        results_table(algo=None, alpha=np.nan, env="Hopper-v5", param="mass_scale", values=(0.5, 1.0, 2.0)),
    ], ignore_index=True)
    out = tmp_path / "normalized.png"
    plot_robustness(table, out, normalize=True)
    assert out.stat().st_size > 10_000


def test_plot_rejects_other_extensions_and_missing_columns(tmp_path):
    with pytest.raises(InvalidInputError, match=r"\.png or \.pdf"):
        plot_robustness(results_table(), tmp_path / "fig.jpg")
    with pytest.raises(InvalidInputError, match="lack column"):
        plot_robustness(results_table().drop(columns=["return"]), tmp_path / "fig.png")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("content", "match"), [
    ("env,param,value\nCartPole-v1,pole_length,1.0\n", r"lacks column\(s\) algo, alpha, penalize, return"),
    ("", "is empty"),
    (",".join(RESULT_COLUMNS) + "\n", "has no rows"),
    (",".join(RESULT_COLUMNS) + "\nCartPole-v1,qrdqn,0,both,0,pole_length,long,0,10,10\n", "non-number"),
])
def test_read_results_bad_files(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(InvalidInputError, match=match) as info:
        read_results([path])
    assert str(path) in str(info.value)


def test_read_results_missing_file(tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        read_results([tmp_path / "nope.csv"])


def test_cli_plot(two_files, tmp_path, capsys):
    out = tmp_path / "fig.png"
    assert run(["plot", str(two_files[0]), str(two_files[1]), "--out", str(out), "--normalize"]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    assert "32 episodes in 2 file(s)" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["missing_columns", "bad_extension", "missing_file"])
def test_cli_plot_bad_input(two_files, tmp_path, capsys, case):
    bad = tmp_path / "bad.csv"
    bad.write_text("env,value\nCartPole-v1,1.0\n")
    out = tmp_path / "fig.png"
    args = {
        "missing_columns": [str(two_files[0]), str(bad), "--out", str(out)],
        "bad_extension": [str(two_files[0]), "--out", str(tmp_path / "fig.svg")],
        "missing_file": [str(tmp_path / "nope.csv"), "--out", str(out)],
    }[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert run(["plot", *args]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1 and "Traceback" not in captured.err
    if case == "missing_columns":
        assert str(bad) in captured.err and "algo" in captured.err and "return" in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no figure, no temporary file


def test_failed_plot_keeps_the_previous_figure(two_files, tmp_path):
    out = tmp_path / "fig.png"
    plot_robustness(read_results(list(two_files)), out)
    previous = out.read_bytes()
    with pytest.raises(InvalidInputError):
        plot_robustness(pd.DataFrame(columns=RESULT_COLUMNS), out)
    assert out.read_bytes() == previous
