"""The ``robustdrl`` command line.

Bad input (unknown names, out-of-range values, missing or corrupted run folders) ends with a
one-line ``error: ...`` on stderr and exit code 2, never a traceback, and leaves no partial output.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from robustdrl.errors import InvalidInputError

app = typer.Typer(
    name="robustdrl",
    help="Robust RL through a distributional risk-averse objective (act on mean - alpha*std).",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def fail(message: str) -> None:
    raise InvalidInputError(message)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are parsed as JSON where possible (numbers, lists, null)."""
    overrides: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            fail(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        overrides[key.strip()] = value
    return overrides


def risk_text(agent: Any) -> str:
    """``alpha=1`` for mean - alpha*std (as before), ``risk=cvar param=0.25`` for another measure."""
    return f"alpha={agent.alpha:g}" if agent.risk == "mean_std" else f"risk={agent.risk} param={agent.alpha:g}"


def load_policy(run: str):
    """A run folder (or a ``pretrained:`` name) as an agent."""
    from robustdrl.agents.base import Agent

    return Agent.load(run)


@app.command()
def train(
    algo: Annotated[str, typer.Option(help="Algorithm: qrdqn (and the others registered in robustdrl.ALGOS).")] = "qrdqn",
    env: Annotated[str, typer.Option(help="Gymnasium env id, e.g. CartPole-v1.")] = "CartPole-v1",
    alpha: Annotated[float, typer.Option(help="Penalty alpha >= 0 of mean - alpha*std (--risk mean_std).")] = 0.0,
    penalize: Annotated[str, typer.Option(help="Where the penalty applies: none, train, test, both.")] = "both",
    risk: Annotated[str, typer.Option(
        help="Risk measure of qrdqn/tqc: mean_std (mean - alpha*std), cvar, wang, power, cpw.")] = "mean_std",
    risk_param: Annotated[float | None, typer.Option(
        help="Its parameter: cvar beta in (0, 1]; wang/power eta (< 0 averse); cpw eta >= 0.28 (1: the mean). "
             "For mean_std, another name for --alpha.")] = None,
    config: Annotated[str | None, typer.Option(help="Named config (default: the one named after the env).")] = None,
    steps: Annotated[int, typer.Option(help="Env steps to train for (> 0).")] = 50_000,
    seed: Annotated[int, typer.Option(help="Random seed (>= 0).")] = 0,
    out: Annotated[Path, typer.Option(help="Run folder to write.")] = Path("runs/run"),
    overwrite: Annotated[bool, typer.Option(help="Replace a run already in --out.")] = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config field: key=value (repeatable).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    checkpoint_every: Annotated[int, typer.Option(help="Save the run folder every N steps (0: only at the end).")] = 0,
    backend: Annotated[str, typer.Option(
        help="auto: the fully jitted JAX loop for qrdqn on a JAX-native env (CartPole, Acrobot), else the "
             "Gymnasium host loop; jax: the jitted loop (qrdqn, tqc, sac, ppo on CartPole, Acrobot, Pendulum); "
             "gymnasium.")] = "auto",
    cores: Annotated[int | None, typer.Option(
        help="Pin training to this many CPU cores (small networks train ~1.5x faster on one pinned core).")] = None,
) -> None:
    """Train an agent and write its run folder (config.json, model.safetensors, metrics.csv, tb/)."""
    from robustdrl import runs
    from robustdrl.agents.base import agent_class

    if steps <= 0:
        fail(f"--steps must be > 0, got {steps}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    if checkpoint_every < 0:
        fail(f"--checkpoint-every must be >= 0, got {checkpoint_every}")
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a folder")
    if runs.is_run_folder(out) and not overwrite:
        fail(f"--out {out} already holds a run; pass --overwrite to replace it")
    from robustdrl.envs.native import is_native
    from robustdrl.fastpath import AUTO_FAST_ALGOS, FAST_ALGOS, train_many

    if cores is not None:
        import os

        allowed = sorted(os.sched_getaffinity(0))
        if not 1 <= cores <= len(allowed):
            fail(f"--cores must be between 1 and {len(allowed)} (the cores this process may use), got {cores}")
        # Before the first JAX computation, so XLA's thread pool is created on the pinned cores.
        os.sched_setaffinity(0, allowed[:cores])
    if backend not in ("auto", "jax", "gymnasium"):
        fail(f"--backend must be auto, jax or gymnasium; got {backend!r}")
    agent_cls = agent_class(algo)
    overrides = parse_overrides(set_ or [])
    # Building the agent validates env id, action space, config name, overrides, the risk measure,
    # its parameter and penalize before anything is written.
    agent = agent_cls(env, alpha=alpha, penalize=penalize, seed=seed, config=config, risk=risk,
                      risk_param=risk_param, **overrides)
    fast_ok = algo in FAST_ALGOS and is_native(env)
    if backend == "jax" and not fast_ok:
        fail(f"--backend jax needs a JAX-native env ({', '.join(sorted(['CartPole-v1', 'Acrobot-v1', 'Pendulum-v1']))}) "
             f"and an algo in {', '.join(FAST_ALGOS)}; got {algo} on {env}")
    use_jax = backend == "jax" or (backend == "auto" and fast_ok and algo in AUTO_FAST_ALGOS)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.training-"))
    try:
        started = time.perf_counter()
        if use_jax:
            if progress:
                typer.echo(f"training {algo} on {env} with the fully jitted JAX loop (one compiled program)...", err=True)
            result = train_many(algo, env, agent.config, seeds=[seed], alphas=[agent.alpha], penalize=penalize,
                                total_timesteps=steps)
            config_name = agent.config_name
            agent = result.to_agent(0)
            agent.config_name = config_name
            write_tensorboard(staging, agent.metrics)
        else:
            agent.learn(steps, progress_bar=progress, log_dir=staging, checkpoint_every=checkpoint_every or None)
        elapsed = time.perf_counter() - started
        agent.save(staging)
        # Swap the finished run into place: --out holds either the complete new run or the old one.
        if out.exists():
            trash = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
            out.rename(trash / "run")
            staging.rename(out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    recent = [row["episode_return"] for row in agent.metrics[-10:]]
    mean_recent = sum(recent) / len(recent) if recent else float("nan")
    typer.echo(
        f"trained {algo} on {env} for {steps} steps in {elapsed:.1f} s ({steps / elapsed:.0f} steps/s); "
        f"{len(agent.metrics)} episodes, last-10 mean return {mean_recent:.1f}; run folder {out}"
    )


def write_tensorboard(folder: Path, metrics: list[dict[str, Any]]) -> None:
    """TensorBoard events from metric rows (for runs trained inside one compiled program)."""
    from tensorboardX import SummaryWriter

    with SummaryWriter(str(folder / "tb")) as writer:
        for row in metrics:
            writer.add_scalar("rollout/episode_return", row["episode_return"], row["step"])


@app.command()
def evaluate(
    run: Annotated[str, typer.Argument(help="Run folder, or a shipped model pretrained:NAME (see `robustdrl pretrained`).")],
    episodes: Annotated[int, typer.Option(help="Episodes per value (>= 1).")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the first episode; episode i uses seed + i.")] = 0,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    param: Annotated[str | None, typer.Option(help="Physics parameter to perturb, e.g. pole_length.")] = None,
    values: Annotated[str | None, typer.Option(help="start:stop:count (inclusive linspace) or a comma list.")] = None,
    out: Annotated[Path | None, typer.Option(help="CSV file for the tidy per-episode table (with --param).")] = None,
) -> None:
    """Evaluate a run at nominal physics, or over a grid of perturbed physics with --param."""
    if episodes < 1:
        fail(f"--episodes must be >= 1, got {episodes}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    if param is None:
        if values is not None or out is not None:
            fail("--values and --out need --param")
        agent = load_policy(run)
        result = agent.evaluate(episodes=episodes, seed=seed)
        if json_:
            typer.echo(json.dumps(result))
        else:
            typer.echo(f"{result['env']} {result.get('algo', '')} {risk_text(agent)}: "
                       f"mean return {result['mean']:.2f} +- {result['std']:.2f} over {episodes} episodes")
        return
    from robustdrl.evaluation import evaluate_robustness, parse_values, summarize, summarize_curves
    from robustdrl.runs import atomic_write_text

    if values is None:
        fail("--param needs --values (start:stop:count, e.g. 0.5:2.0:16, or a comma list)")
    if out is not None and out.is_dir():
        fail(f"--out {out} is a folder; give a CSV file name")
    grid = parse_values(values)
    agent = load_policy(run)
    if agent.env_id is None:
        fail(f"{run} does not record an env id")
    # Every name and value is checked before an episode runs; the table is written only when complete.
    table = evaluate_robustness(agent, agent.env_id, param, grid, episodes=episodes, seed=seed)
    if out is not None:
        target = out
    elif run.startswith("pretrained:"):  # not inside the package: a file in the working directory
        target = Path("evaluation") / f"{run.removeprefix('pretrained:').replace('/', '-')}-{param}.csv"
    else:
        target = Path(run) / "evaluation" / f"{param}.csv"
    atomic_write_text(target, table.to_csv(index=False))
    summary = summarize(table)
    curves = summarize_curves(table)
    if json_:
        typer.echo(json.dumps({"values": json.loads(summary.to_json(orient="records")),
                               "curves": json.loads(curves.to_json(orient="records")), "out": str(target)}))
    else:
        columns = ["value", "episodes", "mean", "std", "ci_low", "ci_high", "iqm", "normalized_mean"]
        typer.echo(f"{agent.env_id} {agent.algo} {risk_text(agent)} penalize={agent.penalize}: return against {param}")
        typer.echo(summary[columns].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        curve = curves.iloc[0]
        typer.echo(f"worst mean {curve['worst_mean']:.2f} at {param}={curve['worst_value']:g}; "
                   f"mean over the grid {curve['mean_over_grid']:.2f}")
        typer.echo(f"wrote {len(table)} rows to {target}")


@app.command()
def params(env_id: Annotated[str, typer.Argument(help="Env id, e.g. CartPole-v1.")]) -> None:
    """List an env's perturbable physics parameters: name, default, valid range, unit."""
    from robustdrl.envs import param_specs

    specs = param_specs(env_id)
    width = max(len("parameter"), *(len(s.name) for s in specs))
    ranges = [f"[{s.low:g}, {s.high:g}]" for s in specs]
    range_width = max(len("range"), *(len(r) for r in ranges))
    unit_width = max(len("unit"), *(len(s.unit) for s in specs))
    typer.echo(f"{'parameter':<{width}}  {'default':>7}  {'range':<{range_width}}  {'unit':<{unit_width}}  description")
    for spec, valid in zip(specs, ranges, strict=True):
        typer.echo(f"{spec.name:<{width}}  {spec.default:>7g}  {valid:<{range_width}}  {spec.unit:<{unit_width}}  {spec.description}")


@app.command()
def plot(
    results: Annotated[list[Path], typer.Argument(help="Tidy results CSV file(s) from evaluate --param, or pretrained:NAME.")],
    out: Annotated[Path, typer.Option(help="Figure file (.png or .pdf).")] = Path("robustness.png"),
    normalize: Annotated[bool, typer.Option(help="Divide each curve by its maximum (the paper's normalised figures).")] = False,
) -> None:
    """Mean return against the perturbed parameter, one line per (algo, alpha, penalize), shaded 95% CI."""
    from robustdrl.plots import FIGURE_FORMATS, plot_robustness, read_results

    if out.suffix.lower() not in FIGURE_FORMATS:
        fail(f"--out {out} must end in .png or .pdf")
    table = read_results(results)
    plot_robustness(table, out, normalize=normalize)
    typer.echo(f"wrote {out} from {len(table)} episodes in {len(results)} file(s)")


@app.command()
def pretrained(
    experiment: Annotated[str | None, typer.Argument(help="Only this experiment's models (cartpole, acrobot).")] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object per model.")] = False,
) -> None:
    """List the shipped pretrained models with their nominal returns (use them as pretrained:NAME)."""
    from robustdrl.pretrained import list_pretrained, pretrained_info

    names = list_pretrained(experiment)
    if experiment is not None and not names:
        fail(f"no pretrained models for experiment {experiment!r}; shipped: "
             f"{', '.join(sorted({n.split('/')[0] for n in list_pretrained()}))}")
    for name in names:
        entry = pretrained_info(name)
        run, nominal = entry["run"], entry["nominal"]
        if json_:
            typer.echo(json.dumps({"name": f"pretrained:{name}", "algo": run["algo"], "env": run["env_id"],
                                   "alpha": run["alpha"], "risk": (run.get("config") or {}).get("risk", "mean_std"),
                                   "penalize": run["penalize"], "seed": run["seed"],
                                   "steps": run["num_timesteps"], "nominal": nominal}))
        else:
            low, high = nominal["ci95"]
            typer.echo(f"pretrained:{name:<28} {run['env_id']:<12} nominal return {nominal['mean']:8.2f} "
                       f"[{low:.2f}, {high:.2f}] over {nominal['episodes']} episodes")


@app.command()
def sweep(
    experiment: Annotated[str, typer.Argument(help="Experiment YAML file, or a shipped name (cartpole, acrobot, hopper, ...).")],
    out: Annotated[Path, typer.Option(help="Sweep folder, e.g. results/NAME; rerun the same command to resume.")],
    backend: Annotated[str, typer.Option(help="local: a process pool on this machine; ray: Ray tasks.")] = "local",
    workers: Annotated[int | None, typer.Option(help="Worker processes (local) or CPUs of a local Ray (default min(2, cores)).")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster address (with --backend ray); default: a local Ray.")] = None,
    quick: Annotated[bool, typer.Option(help="Run the file's quick: section (fewer seeds, values, steps).")] = False,
    tier: Annotated[str | None, typer.Option(help="Run a named tier of the file's tiers: section (e.g. cpu).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train and evaluate every cell of an experiment; write cells/, results.csv, results.parquet.

    Exit code 1 when a cell failed (see failures.csv and cells/<id>/error.txt), 2 for a bad file.
    """
    from robustdrl.experiments import load_experiment, run_sweep

    spec = load_experiment(experiment, quick=quick, tier=tier)  # everything is checked before anything runs
    summary = run_sweep(spec, out, backend=backend, workers=workers, address=address, progress=progress)
    typer.echo(
        f"sweep {spec.name}: {summary.cells} cells, {summary.completed} run now, {summary.skipped} already done, "
        f"{len(summary.failures)} failed, in {summary.seconds:.1f} s; {summary.rows} rows in {out / 'results.csv'}"
    )
    if summary.failures:
        for cell_id, message in summary.failures.items():
            typer.echo(f"failed: {cell_id}: {message[:300]}", err=True)
        raise CellsFailed(f"{len(summary.failures)} of {summary.cells} cells failed; see {out / 'failures.csv'} "
                          "and cells/<id>/error.txt (rerun the command to retry them)")


class CellsFailed(typer.TyperException):
    """Some sweep cells failed: ``run`` prints the one-line message and returns exit code 1.

    (A TyperException rather than ``typer.Exit(1)``: with ``standalone_mode=False`` click returns an
    Exit's code from ``app()`` instead of raising, and ``run`` does not pass that value on.)
    """

    exit_code = 1

    def format_message(self) -> str:
        return str(self)


@app.command()
def report(
    results_dir: Annotated[Path, typer.Argument(help="Sweep folder holding results.csv (and cells/), e.g. results/NAME.")],
    out: Annotated[Path | None, typer.Option(help="Folder for the report (default RESULTS_DIR/report).")] = None,
) -> None:
    """Figures (PNG and PDF) and report.md: nominal, worst-case and grid-mean return, IQM and 95% CI over seeds."""
    from robustdrl.report import make_report

    folder = make_report(results_dir, out)
    typer.echo(f"wrote {folder / 'report.md'} and its figures in {folder}")


REPRODUCIBLE = ("cartpole", "acrobot", "hopper", "walker2d", "halfcheetah")
# Rough single-machine cost of the full experiments on a 2-core CPU (the paper used one CPU core for
# 3-6 hours per continuous-control run), said up front so nobody starts one by accident.
FULL_COST = {
    "hopper": "about 1M steps x (6 alphas + SAC) x 3 seeds of TQC/SAC: weeks on 2 cores",
    "walker2d": "about 1M steps x (6 alphas + SAC) x 3 seeds of TQC/SAC: weeks on 2 cores",
    "halfcheetah": "about 1M steps x (6 alphas + SAC) x 3 seeds of TQC/SAC: weeks on 2 cores",
}


@app.command()
def reproduce(
    experiment: Annotated[str, typer.Argument(help=f"One of {', '.join(REPRODUCIBLE)}.")],
    quick: Annotated[bool, typer.Option(help="Fewer seeds, grid points and steps (minutes on a laptop).")] = False,
    tier: Annotated[str | None, typer.Option(help="A named tier of the experiment (hopper, walker2d, halfcheetah: cpu).")] = None,
    out: Annotated[Path | None, typer.Option(help="Sweep folder (default results/NAME, results/NAME-quick or results/NAME-TIER).")] = None,
    backend: Annotated[str, typer.Option(help="local or ray.")] = "local",
    workers: Annotated[int | None, typer.Option(help="Worker processes / Ray CPUs.")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster address (with --backend ray).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """The paper's experiment in one command: the shipped sweep, then its report (resumable)."""
    from robustdrl.experiments import load_experiment, run_sweep
    from robustdrl.report import make_report

    if experiment not in REPRODUCIBLE:
        fail(f"unknown experiment {experiment!r}; allowed: {', '.join(REPRODUCIBLE)}")
    spec = load_experiment(experiment, quick=quick, tier=tier)
    folder = out if out is not None else Path("results") / (f"{experiment}-{spec.tier}" if spec.tier else experiment)
    if experiment in FULL_COST and spec.tier is None:
        typer.echo(f"note: the full {experiment} experiment is {FULL_COST[experiment]}; consider "
                   "--backend ray --address ADDR on a cluster, or --quick for a smoke run.", err=True)
    summary = run_sweep(spec, folder, backend=backend, workers=workers, address=address, progress=progress)
    report_folder = make_report(folder)
    typer.echo(f"reproduce {experiment}{f' --tier {spec.tier}' if spec.tier else ''}: {summary.cells} cells in {summary.seconds:.0f} s; "
               f"report in {report_folder / 'report.md'}")
    if summary.failures:
        raise CellsFailed(f"{len(summary.failures)} of {summary.cells} cells failed; see {folder / 'failures.csv'} "
                          "(rerun the command to retry them)")


def run(argv: list[str] | None = None) -> int:
    """Run the command line and return its exit code: 2 with a one-line error for bad input."""
    try:
        # With standalone_mode=False a command's typer.Exit(code) comes back as the return value.
        code = app(args=argv, standalone_mode=False, prog_name="robustdrl")
        if isinstance(code, int):
            return code
    except InvalidInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except typer.TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError" and getattr(exc, "ctx", None) is not None:
            typer.echo(exc.ctx.get_help())
            return 0
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        typer.echo(f"error: {' '.join(str(message).split())}", err=True)
        return int(getattr(exc, "exit_code", 2))
    return 0


def main() -> None:
    """Console entry point."""
    sys.exit(run())


if __name__ == "__main__":
    main()
