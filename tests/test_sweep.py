"""Sweeps: experiment-file validation, resume after SIGKILL, Ray = local, failures recorded.

The sweeps here are tiny (hidden [16], a few hundred steps, 2 values x 2 episodes) and share one
JAX compilation cache, so the programs compile once for the whole module.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from robustdrl.cli import run
from robustdrl.errors import InvalidInputError
from robustdrl.experiments import build_units, load_experiment, run_sweep, shipped_experiments
from robustdrl.experiments.files import find_experiment

REPO = Path(__file__).resolve().parents[1]
TINY_QRDQN = "{hidden: [16], learning_starts: 64, train_freq: 64, gradient_steps: 4}"
TINY = f"""\
name: tiny
envs: [CartPole-v1]
seeds: [0, 1]
steps: 640
evaluation: {{param: pole_length, values: [0.8, 1.6], episodes: 2}}
algos:
  - algo: qrdqn
    config: cartpole
    alpha: [0, 1]
    penalize: [both]
    overrides: {TINY_QRDQN}
  - algo: ppo
    config: ppo-cartpole
    steps: 256
    seeds: [0]
    overrides: {{hidden: [16], n_envs: 2, n_steps: 64, batch_size: 64, n_epochs: 1}}
"""
TINY_CELLS = 5


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("exp") / "tiny.yaml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def reference(tiny_file, tmp_path_factory):
    """An uninterrupted sweep of the tiny experiment, in this process (the inline executor: the
    sweep's bookkeeping without workers to start; the tests that compare with it run inline too)."""
    out = tmp_path_factory.mktemp("sweeps") / "reference"
    summary = run_sweep(tiny_file, out, executor="inline", progress=False)
    assert summary.ok and summary.completed == TINY_CELLS and summary.skipped == 0
    return out


@pytest.fixture(scope="module")
def pool_reference(tiny_file, tmp_path_factory):
    """The same sweep on the local process pool (single-threaded XLA workers), for the tests of
    the pool and of Ray, whose workers compute alike."""
    out = tmp_path_factory.mktemp("sweeps") / "pool-reference"
    summary = run_sweep(tiny_file, out, workers=2, progress=False)
    assert summary.ok and summary.completed == TINY_CELLS and summary.skipped == 0
    return out


def read_table(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "results.csv", keep_default_na=False, na_values=["", "nan", "NaN"])


def done_cells(out: Path) -> list[str]:
    cells = out / "cells"
    return sorted(p.name for p in cells.iterdir() if (p / "complete.json").is_file()) if cells.is_dir() else []


# ----------------------------------------------------------------------------------------------
# Experiment files
# ----------------------------------------------------------------------------------------------


def test_cells_units_and_ids(tiny_file):
    experiment = load_experiment(tiny_file)
    ids = [c.cell_id for c in experiment.cells()]
    assert ids == [
        "CartPole-v1__qrdqn__cartpole__a0__both__s0", "CartPole-v1__qrdqn__cartpole__a0__both__s1",
        "CartPole-v1__qrdqn__cartpole__a1__both__s0", "CartPole-v1__qrdqn__cartpole__a1__both__s1",
        "CartPole-v1__ppo__ppo-cartpole__a0__none__s0",
    ]
    units = build_units(experiment.cells())
    # One vmapped fast-path unit per (alpha, penalize) over the seeds; PPO runs on the host loop, alone.
    assert [(u.kind, len(u.cells)) for u in units] == [("fast", 2), ("fast", 2), ("host", 1)]
    assert experiment.evaluation.values == (0.8, 1.6) and experiment.evaluation.episodes == 2


def test_loop_key_sends_cells_to_the_fast_path_or_the_host_loop(tmp_path):
    path = tmp_path / "loops.yaml"
    path.write_text(TINY.replace("steps: 640\n", "steps: 640\nloop: gymnasium\n").replace(
        "    config: ppo-cartpole\n", "    config: ppo-cartpole\n    loop: jax\n"))
    experiment = load_experiment(path)
    # The file's default sends QR-DQN to the host loop (one unit per cell); PPO's entry takes the fast path.
    assert [(u.kind, len(u.cells)) for u in build_units(experiment.cells())] == [("host", 1)] * 4 + [("fast", 1)]
    # A non-default loop changes the numbers: it is in the normal form; auto (the default) is not.
    assert {a.get("loop") for a in experiment.to_json()["algos"]} == {"gymnasium", "jax"}
    assert all("loop" not in a for a in load_experiment("cartpole").to_json()["algos"])
    assert {u.kind for u in build_units(load_experiment("pendulum").cells())} == {"fast"}


def test_batch_entry_trains_an_entry_in_one_program_and_writes_every_cell(tmp_path):
    path = tmp_path / "batched.yaml"
    path.write_text(TINY.replace("    penalize: [both]\n", "    penalize: [both]\n    batch: entry\n"))
    experiment = load_experiment(path)
    # Both alphas' seeds in one vmapped unit; PPO (host loop) alone, as before.
    assert [(u.kind, len(u.cells)) for u in build_units(experiment.cells())] == [("fast", 4), ("host", 1)]
    assert [a.get("batch") for a in experiment.to_json()["algos"]] == ["entry", None]  # the default is not written
    assert all("batch" not in a for a in load_experiment(REPO / "experiments" / "cartpole.yaml").to_json()["algos"])
    summary = run_sweep(path, tmp_path / "out", executor="inline", progress=False, only=["*qrdqn*"])
    assert summary.ok and summary.completed == 4
    from robustdrl import load

    table = read_table(tmp_path / "out")
    for cell in experiment.cells()[:4]:
        agent = load(tmp_path / "out" / "cells" / cell.cell_id)
        assert (agent.alpha, agent.seed, agent.penalize) == (cell.alpha, cell.seed, "both")
        # Each cell holds its own agent's rows only: 2 values x 2 episodes.
        rows = pd.read_csv(tmp_path / "out" / "cells" / cell.cell_id / "evaluation.csv")
        assert len(rows) == 4 and set(rows["alpha"]) == {cell.alpha} and set(rows["seed"]) == {cell.seed}
    assert len(table) == 4 * 4 and not table.duplicated(["cell_id", "value", "episode"]).any()
    assert (table.groupby("cell_id")["alpha"].nunique() == 1).all()
    assert not [p for p in (tmp_path / "out" / "cells").iterdir() if p.name.startswith(".partial")]


def test_the_repo_experiment_files_are_the_packaged_ones():
    names = shipped_experiments()
    assert names == ["acrobot", "acrobot_measures", "cartpole", "cartpole_measures", "halfcheetah", "hopper",
                     "invertedpendulum", "pendulum", "walker2d"]
    for name in names:  # experiments/NAME.yaml links to the one packaged file
        assert (REPO / "experiments" / f"{name}.yaml").resolve() == find_experiment(name).resolve(), name


def test_shipped_cartpole_full_and_quick():
    full = load_experiment("cartpole")
    cells = full.cells()
    # 5 seeds x (5 alphas both + 2 alphas x {train, test}) QR-DQN + 5 PPO.
    assert len(cells) == 5 * (5 + 4) + 5
    assert full.evaluation.param == "pole_length" and full.evaluation.values[0] == 0.5
    assert full.evaluation.values[-1] == 2.0 and 1.0 in full.evaluation.values and full.evaluation.episodes == 20
    assert {c.steps for c in cells if c.algo == "ppo"} == {100_000} and {c.steps for c in cells if c.algo == "qrdqn"} == {50_000}
    quick = load_experiment("cartpole", quick=True)
    assert sorted({(c.algo, c.alpha, c.penalize) for c in quick.cells()}) == [
        ("ppo", 0.0, "none"), ("qrdqn", 0.0, "both"), ("qrdqn", 1.0, "both"), ("qrdqn", 3.0, "both")]
    assert {c.seed for c in quick.cells()} == {0, 1} and {c.steps for c in quick.cells()} == {30_000}
    assert len(quick.evaluation.values) == 8 and quick.evaluation.episodes == 10
    # Two programs in all, one per worker: PPO's two seeds, and QR-DQN's six cells, on 64 x 64 layers.
    assert [(u.kind, len(u.cells)) for u in build_units(quick.cells())] == [("fast", 2), ("fast", 6)]
    assert {c.config for c in quick.cells()} == {"cartpole-small", "ppo-cartpole-small"}
    assert "2 of 5 seeds" in quick.tier_description


BAD_FILES = {
    "unknown top-level key": ("foo: 1\n", "foo: unknown key"),
    "unknown algo key": ("", "algos[0].alhpa: unknown key", {"alhpa": "[1]"}),
    "seeds not a list": ("", "seeds: must be a list", None, {"seeds": '"0"'}),
    "steps not an integer": ("", "steps: must be an integer", None, {"steps": "fast"}),
    "seed not an integer": ("", "seeds[1]: must be an integer", None, {"seeds": "[0, 1.5]"}),
    "empty envs": ("", "envs: must not be empty", None, {"envs": "[]"}),
    "empty alpha list": ("", "algos[0].alpha: must not be empty", {"alpha": "[]"}),
    "unknown env": ("", "envs[0]: unknown env id 'NoSuchEnv-v0'", None, {"envs": "[NoSuchEnv-v0]"}),
    "unknown algo": ("", "algos[0].algo: unknown algo 'dqn'; allowed:", {"algo": "dqn"}),
    "unknown config": ("", "algos[0].config: unknown config 'nope' for qrdqn; allowed: acrobot, cartpole", {"config": "nope"}),
    "unknown override": ("", "algos[0].overrides.hiden: unknown QRDQNConfig field", {"overrides": "{hiden: [16]}"}),
    "unknown parameter": ("", "evaluation.param: unknown parameter 'pole_size'", None,
                          {"evaluation": "{param: pole_size, values: [1.0]}"}),
    "value out of range": ("", "evaluation.values[1]:", None, {"evaluation": "{param: pole_length, values: [0.5, 50]}"}),
    "negative alpha": ("", "algos[0].alpha[1]: must be >= 0; got -1", {"alpha": "[0, -1]"}),
    "bad penalize mode": ("", "algos[0].penalize[0]: must be one of none, train, test, both", {"penalize": "[always]"}),
    "discrete algo on a continuous env": ("", "algos[0].algo: qrdqn cannot run on Pendulum-v1", None,
                                          {"envs": "[Pendulum-v1]", "evaluation": "{param: mass, values: [1.0]}"}),
    "alpha on an algo without a distributional critic": ("", "algos[0].alpha: ppo has no distributional critic",
                                                         {"algo": "ppo", "config": "ppo-cartpole"}),
    "unknown loop": ("", "loop: must be one of auto, jax, gymnasium; got 'fast'", None, {"loop": "fast"}),
    "unknown entry loop": ("", "algos[0].loop: must be one of auto, jax, gymnasium", {"loop": "gpu"}),
    "fast path on a host-only env": ("", "algos[0].loop: loop jax needs a JAX-native env; Hopper-v5 is not one",
                                     {"algo": "tqc", "config": "tqc-default", "loop": "jax"},
                                     {"envs": "[Hopper-v5]", "evaluation": "{param: mass_scale, values: [1.0]}"}),
    "unknown batch": ("", "batch: must be one of seeds, entry; got 'all'", None, {"batch": "all"}),
    "unknown entry batch": ("", "algos[0].batch: must be one of seeds, entry; got 'alpha'", {"batch": "alpha"}),
    "batch entry on the host loop": ("", "algos[0].batch: batch entry needs the fast path, and qrdqn on CartPole-v1 "
                                     "with loop gymnasium takes the host loop", {"batch": "entry", "loop": "gymnasium"}),
}


def bad_file_text(case) -> str:
    extra, _, algo_fields, top_fields = (*case, None, None)[:4]
    top = {"envs": "[CartPole-v1]", "seeds": "[0, 1]", "steps": "640",
           "evaluation": "{param: pole_length, values: [0.8, 1.6], episodes: 2}", **(top_fields or {})}
    algo = {"algo": "qrdqn", "config": "cartpole", "alpha": "[0, 1]", **(algo_fields or {})}
    lines = [f"{k}: {v}" for k, v in top.items()]
    lines.append("algos:")
    lines.append("  - " + "\n    ".join(f"{k}: {v}" for k, v in algo.items()))
    return "\n".join(lines) + "\n" + extra


@pytest.mark.parametrize("case", list(BAD_FILES), ids=list(BAD_FILES))
def test_bad_experiment_files_are_refused_before_anything_runs(case, tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(bad_file_text(BAD_FILES[case]))
    out = tmp_path / "out"
    assert run(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {path}: ") and "\n" not in err and "Traceback" not in err, err
    assert BAD_FILES[case][1] in err, err
    assert not out.exists()


def test_invalid_yaml_missing_quick_and_unknown_file(tmp_path, capsys, tiny_file):
    path = tmp_path / "broken.yaml"
    path.write_text("envs: [CartPole-v1\nseeds: [0]\n")
    assert run(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    assert f"error: {path}: is not valid YAML at line" in capsys.readouterr().err
    assert run(["sweep", str(tiny_file), "--out", str(tmp_path / "o"), "--quick"]) == 2
    assert f"{tiny_file}: quick: --quick needs a quick: section" in capsys.readouterr().err
    assert run(["sweep", "no-such-experiment", "--out", str(tmp_path / "o")]) == 2
    assert "shipped experiments: acrobot, acrobot_measures, cartpole" in capsys.readouterr().err
    with pytest.raises(InvalidInputError, match="--executor must be one of local, ray, inline"):
        run_sweep(tiny_file, tmp_path / "o", executor="slurm")
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------------------------
# Sweeps
# ----------------------------------------------------------------------------------------------


def test_derived_tables_are_rebuilt_from_the_cells(reference, tmp_path):
    from robustdrl.experiments.sweep import rebuild_tables
    from robustdrl.report import read_sweep_results

    kept = tmp_path / "kept"
    shutil.copytree(reference, kept, ignore=shutil.ignore_patterns("results.csv", "results.parquet", "report"))
    assert len(read_sweep_results(kept)) == len(read_table(reference))  # the report rebuilds what is missing
    assert (kept / "results.csv").read_bytes() == (reference / "results.csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_parquet(kept / "results.parquet"), pd.read_parquet(reference / "results.parquet"))
    # A table older than a finished cell (written before the cell finished) is rebuilt too.
    stale = read_table(reference).iloc[:2]
    (kept / "results.csv").write_text(stale.to_csv(index=False))
    os.utime(kept / "results.csv", (1, 1))
    assert len(read_sweep_results(kept)) == len(read_table(reference))
    # So is a table without a cell moved in from another sweep folder, its marker older than the table.
    moved = sorted((kept / "cells").iterdir())[-1]
    shutil.move(moved, tmp_path / moved.name)
    rebuild_tables(kept)
    shutil.move(tmp_path / moved.name, moved)
    os.utime(moved / "complete.json", (1, 1))
    assert len(read_sweep_results(kept)) == len(read_table(reference))
    (kept / "experiment.json").write_text("{")
    (kept / "results.csv").unlink()
    with pytest.raises(InvalidInputError, match=r"cannot rebuild its tables from experiment.json .*JSONDecodeError"):
        rebuild_tables(kept)


def test_sweep_writes_cells_table_and_spec(reference):
    table = read_table(reference)
    assert list(table.columns) == ["env", "algo", "alpha", "penalize", "seed", "param", "value", "episode",
                                   "return", "length", "risk", "cell_id"]
    assert (table["risk"] == "mean_std").all()
    assert len(table) == TINY_CELLS * 2 * 2 and table["cell_id"].nunique() == TINY_CELLS
    assert not table.duplicated(["cell_id", "value", "episode"]).any()
    assert set(table[table.algo == "ppo"]["penalize"]) == {"none"} and set(table[table.algo == "ppo"]["alpha"]) == {0.0}
    parquet = pd.read_parquet(reference / "results.parquet")
    pd.testing.assert_frame_equal(parquet.reset_index(drop=True), table, check_dtype=False)
    for cell_id in table["cell_id"].unique():
        names = set(os.listdir(reference / "cells" / cell_id))
        assert {"config.json", "model.safetensors", "metrics.csv", "evaluation.csv", "cell.json", "complete.json"} <= names
    spec = json.loads((reference / "experiment.json").read_text())
    assert spec["name"] == "tiny" and len(spec["cells"]) == TINY_CELLS
    assert (reference / "failures.csv").read_text() == "cell_id,error\n"
    # A cell folder is a run folder: the agent loads and predicts.
    from robustdrl import load

    agent = load(reference / "cells" / "CartPole-v1__qrdqn__cartpole__a1__both__s1")
    assert agent.alpha == 1.0 and agent.seed == 1 and agent.config.hidden == (16,)


def test_rerun_skips_finished_cells_and_other_experiment_is_refused(reference, tiny_file, tmp_path, capsys):
    before = read_table(reference)
    summary = run_sweep(tiny_file, reference, progress=False)
    assert summary.skipped == TINY_CELLS and summary.completed == 0 and summary.ok
    pd.testing.assert_frame_equal(read_table(reference), before)
    other = tmp_path / "other.yaml"
    other.write_text(TINY.replace("values: [0.8, 1.6]", "values: [0.8, 1.7]"))
    assert run(["sweep", str(other), "--out", str(reference), "--no-progress"]) == 2
    assert "holds results of a different experiment ('tiny')" in capsys.readouterr().err


def test_only_runs_a_share_and_shares_from_two_machines_merge_into_the_reference(reference, tiny_file, tmp_path, capsys):
    machine_a, machine_b = tmp_path / "a", tmp_path / "b"
    summary = run_sweep(tiny_file, machine_a, executor="inline", progress=False, only=["*__s1"])
    assert summary.completed == 2 and summary.cells == TINY_CELLS
    assert done_cells(machine_a) == ["CartPole-v1__qrdqn__cartpole__a0__both__s1", "CartPole-v1__qrdqn__cartpole__a1__both__s1"]
    assert set(read_table(machine_a)["cell_id"]) == set(done_cells(machine_a))
    assert run(["sweep", str(tiny_file), "--out", str(machine_b), "--no-progress", "--executor", "inline",
                "--only", "*__s0", "--only", "*__ppo__*"]) == 0
    assert len(done_cells(machine_b)) == 3
    # cells/ copied together: the whole sweep is done and equals the one-machine sweep.
    for cell in done_cells(machine_b):
        shutil.copytree(machine_b / "cells" / cell, machine_a / "cells" / cell)
    summary = run_sweep(tiny_file, machine_a, progress=False)
    assert summary.completed == 0 and summary.skipped == TINY_CELLS
    pd.testing.assert_frame_equal(read_table(machine_a), read_table(reference))
    capsys.readouterr()
    assert run(["sweep", str(tiny_file), "--out", str(tmp_path / "c"), "--no-progress", "--only", "*__s7"]) == 2
    err = capsys.readouterr().err
    assert "--only '*__s7' matches no cell of 'tiny'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c").exists()


@pytest.mark.slow  # a child process signalled or killed mid-run: the second tier
def test_sigkill_mid_sweep_then_rerun_gives_the_uninterrupted_table(pool_reference, tiny_file, tmp_path):
    out = tmp_path / "killed"
    process = subprocess.Popen(
        [sys.executable, "-m", "robustdrl.cli", "sweep", str(tiny_file), "--out", str(out), "--no-progress"],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not done_cells(out) and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the driver and its workers, mid-flight
        process.wait()
    finished = done_cells(out)
    assert 0 < len(finished) < TINY_CELLS, finished
    if (out / "results.csv").exists():  # whatever exists is whole (written by rename)
        read_table(out)

    summary = run_sweep(tiny_file, out, workers=2, progress=False)
    assert summary.ok and summary.skipped == len(finished) and summary.completed == TINY_CELLS - len(finished)
    table = read_table(out)
    assert not table.duplicated(["cell_id", "value", "episode"]).any()
    pd.testing.assert_frame_equal(table, read_table(pool_reference), check_exact=True)
    assert not [p for p in os.listdir(out / "cells") if p.startswith(".")]  # no staging leftovers


@pytest.mark.slow  # starting Ray's daemons takes seconds; the ray extra is installed for the second tier
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # Ray starts its daemons from this process
def test_ray_executor_gives_the_local_table(pool_reference, tiny_file, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    summary = run_sweep(tiny_file, out, executor="ray", workers=2, progress=False)
    assert summary.ok and summary.completed == TINY_CELLS
    pd.testing.assert_frame_equal(read_table(out), read_table(pool_reference), check_exact=True)


def test_a_failing_cell_is_recorded_and_the_others_go_on(tmp_path, capsys):
    # steps < train_freq passes validation but the fast path refuses it when the cell runs.
    path = tmp_path / "failing.yaml"
    path.write_text(f"""\
envs: [CartPole-v1]
seeds: [0, 1]
steps: 640
evaluation: {{param: pole_length, values: [0.8, 1.6], episodes: 2}}
algos:
  - algo: qrdqn
    config: cartpole
    overrides: {TINY_QRDQN}
  - algo: qrdqn
    config: cartpole
    label: broken
    steps: 10
    overrides: {{hidden: [16], learning_starts: 5, train_freq: 64, gradient_steps: 4}}
""")
    out = tmp_path / "out"
    assert run(["sweep", str(path), "--out", str(out), "--no-progress", "--executor", "inline"]) == 1
    captured = capsys.readouterr()
    assert "2 failed" in captured.out and "failed: CartPole-v1__qrdqn__broken__a0__both__s0" in captured.err
    assert captured.err.strip().splitlines()[-1].startswith("error: 2 of 4 cells failed; see ")
    failures = pd.read_csv(out / "failures.csv")
    assert sorted(failures["cell_id"]) == ["CartPole-v1__qrdqn__broken__a0__both__s0", "CartPole-v1__qrdqn__broken__a0__both__s1"]
    assert failures["error"].str.contains("less than one train_freq").all()
    error = (out / "cells" / "CartPole-v1__qrdqn__broken__a0__both__s0" / "error.txt").read_text()
    assert "Traceback" in error and "train_freq" in error
    table = read_table(out)
    assert set(table["cell_id"]) == {"CartPole-v1__qrdqn__cartpole__a0__both__s0", "CartPole-v1__qrdqn__cartpole__a0__both__s1"}
    assert len(table) == 2 * 2 * 2


def test_work_units_are_typed_and_hold_the_experiments_cells():
    from robustdrl.experiments.worker import WorkUnit

    cells = load_experiment("cartpole").cells()
    units = build_units(cells, checkpoint_every=500)
    assert all(isinstance(u, WorkUnit) and u.checkpoint_every == 500 for u in units)
    # Every cell once, as the experiment's own Cell value.
    assert sorted(i for u in units for i in u.cell_ids) == sorted(c.cell_id for c in cells)
    assert {c.cell_id: c for u in units for c in u.cells} == {c.cell_id: c for c in cells}
    with pytest.raises(ValueError, match="host .one cell."):
        WorkUnit("host", tuple(cells[:2]))
    with pytest.raises(ValueError, match="a work unit is fast"):
        WorkUnit("vmapped", tuple(cells[:1]))


PERTURBED = """
name: perturbed
description: an observation-noise axis
envs: [CartPole-v1]
seeds: [0, 1]
steps: 640
evaluation:
  param: obs_noise
  values: [0.0, 0.1]
  episodes: 2
algos:
  - algo: qrdqn
    config: cartpole
    alpha: [1]
    overrides: {learning_starts: 256, hidden: [16]}
"""


def test_a_perturbation_is_an_experiments_axis_on_either_loop(tmp_path):
    path = tmp_path / "perturbed.yaml"
    path.write_text(PERTURBED)
    experiment = load_experiment(path)
    assert [u.kind for u in build_units(experiment.cells())] == ["fast"]  # trained vmapped, evaluated on Gymnasium
    run_sweep(experiment, tmp_path / "out", executor="inline", progress=False)
    table = pd.read_csv(tmp_path / "out" / "results.csv")
    assert set(table["param"]) == {"obs_noise"} and sorted(set(table["value"])) == [0.0, 0.1]
    assert len(table) == 2 * 2 * 2
    # Strength 0 is the agent's unperturbed episodes, bit for bit.
    from robustdrl import load

    agent = load(tmp_path / "out" / "cells" / "CartPole-v1__qrdqn__cartpole__a1__both__s1")
    clean = agent.evaluate(episodes=2, seed=0)["returns"]
    assert table[(table["seed"] == 1) & (table["value"] == 0.0)]["return"].tolist() == clean


@pytest.mark.parametrize(("param", "values", "needle"), [
    ("obs_noise", "[0.0, -0.1]", "evaluation.values[1]: obs_noise=-0.1 is outside its valid range"),
    ("action_noise", "[0.0, 0.1]", "action_noise needs continuous (Box) actions"),
    ("adversary_mix", "[0.0, 0.1]", "needs a trained adversary, which an experiment file does not name"),
])
def test_bad_perturbation_axes_in_a_file_are_refused_in_one_line(tmp_path, param, values, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(PERTURBED.replace("param: obs_noise", f"param: {param}").replace("values: [0.0, 0.1]",
                                                                                   f"values: {values}"))
    with pytest.raises(InvalidInputError) as info:
        load_experiment(path)
    assert needle in str(info.value) and "\n" not in str(info.value)
