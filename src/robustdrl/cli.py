"""The ``robustdrl`` command line.

Bad input (unknown names, out-of-range values, missing or corrupted run folders) ends with a
one-line ``error: ...`` on stderr and exit code 2, never a traceback, and leaves no partial output.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from robustdrl import signals
from robustdrl.checkpoint import CHECKPOINT_FILE
from robustdrl.errors import InvalidInputError
from robustdrl.field import DEFAULT_SEEDS, FIELD_SETS, SEARCH_BUDGET
from robustdrl.loops import check_loop, takes_fast_path
from robustdrl.registry import ALGO_PATHS, ALGOS
from robustdrl.validation import INT_LIMIT, check_alpha, check_penalize, show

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


# Fields a command sets through its own options: ``--set`` refuses them rather than give two values.
OPTION_FIELDS = {"algo": "--algo", "env": "--env", "alpha": "--alpha", "penalize": "--penalize", "seed": "--seed",
                 "config": "--config", "risk": "--risk", "risk_param": "--risk-param", "randomize": "--randomize",
                 "steps": "--steps", "uncertainty": "--uncertainty"}


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are parsed as JSON where possible (numbers, lists, null)."""
    overrides: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            fail(f"--set expects key=value, got {show(item)}")
        key, raw = item.split("=", 1)
        if not key.strip():
            fail(f"--set expects key=value with a field name before '=', got {show(item)}")
        if key.strip() in OPTION_FIELDS:
            fail(f"--set {show(key.strip())}: give it with {OPTION_FIELDS[key.strip()]}, not --set")
        try:
            value = json.loads(raw)
        except (ValueError, RecursionError):  # not JSON, too long an integer or too deep: the text as given
            value = raw
        overrides[key.strip()] = value
    return overrides


def risk_text(agent: Any) -> str:
    """``alpha=1`` for mean - alpha*std (as before), ``risk=cvar param=0.25`` for another measure."""
    return f"alpha={agent.alpha:g}" if agent.risk == "mean_std" else f"risk={agent.risk} param={agent.alpha:g}"


def check_run_exists(run: str) -> None:
    """A run that is not a ``pretrained:`` name must be a path that exists (checked before any import)."""
    from robustdrl.registry import LOADER_PATHS

    if not any(str(run).startswith(prefix) for prefix in LOADER_PATHS) and not Path(run).exists():
        fail(f"run folder {run} does not exist")


def load_policy(run: str):
    """A run folder (or a ``pretrained:`` name) as an agent."""
    from robustdrl.agents.base import Agent

    return Agent.load(run)


@app.command()
def train(
    algo: Annotated[str, typer.Option(help=f"Algorithm: {', '.join(ALGOS)}.")] = "qrdqn",
    env: Annotated[str, typer.Option(help="Gymnasium env id, e.g. CartPole-v1.")] = "CartPole-v1",
    alpha: Annotated[float, typer.Option(help="Penalty alpha >= 0 of mean - alpha*std (--risk mean_std).")] = 0.0,
    penalize: Annotated[str, typer.Option(help="Where the penalty applies: none, train, test, both.")] = "both",
    risk: Annotated[str, typer.Option(
        help="Risk measure of qrdqn/tqc: mean_std (mean - alpha*std), mean_var (mean - gamma*Var, the authors' code), cvar, wang, power, cpw.")] = "mean_std",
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
    checkpoint_every: Annotated[int, typer.Option(
        help="Write a resumable checkpoint every N steps into .OUT.partial/ beside --out (0: none).")] = 0,
    resume: Annotated[bool, typer.Option(
        help="Continue the run checkpointed in .OUT.partial/ (the same arguments); without one, start it.")] = False,
    loop: Annotated[str, typer.Option(
        help="auto: the fully jitted JAX loop for qrdqn on a JAX-native env (CartPole, Acrobot), else the "
             "Gymnasium host loop; jax: the jitted loop (every algo on CartPole, Acrobot, Pendulum); "
             "gymnasium.")] = "auto",
    cores: Annotated[int | None, typer.Option(
        help="Pin training to this many CPU cores (small networks train ~1.5x faster on one pinned core).")] = None,
    randomize: Annotated[list[str] | None, typer.Option(
        help="Domain randomisation: NAME=LOW:HIGH (uniform), NAME=V1,V2,... or a named uncertainty set "
             "(e.g. hopper-2d: each of its parameters uniform within its bounds; repeatable); the training "
             "physics are drawn afresh every episode.")] = None,
    uncertainty: Annotated[list[str] | None, typer.Option(
        help="The uncertainty set m2td3 and rarl train over: a named set (e.g. hopper-2d) or NAME=LOW:HIGH "
             "boxes (repeatable).")] = None,
) -> None:
    """Train an agent and write its run folder (config.json, model.safetensors, metrics.csv, tb/).

    With --checkpoint-every N the run trains in .OUT.partial/ beside --out and writes a
    checkpoint there every N steps; if it is killed, rerunning the same command with --resume
    continues from the last checkpoint and ends exactly where the uninterrupted run would.
    """
    from robustdrl.runs import replace_folder, staging_folder

    if algo not in ALGO_PATHS:  # the names only: no agent class imported yet
        fail(f"unknown algo {algo!r}; allowed: {', '.join(sorted(ALGO_PATHS))}")
    check_loop(loop)
    check_penalize(penalize)
    if risk == "mean_std" and risk_param is None:
        check_alpha(alpha)
    from robustdrl.envs import check_env_id

    check_env_id(env)  # Gymnasium's registry only: no JAX, no env built yet
    _check_train_args(steps, seed, checkpoint_every, out, overwrite)
    _pin_cores(cores)
    agent = _build_agent(algo, env, alpha, penalize, seed, config, set_ or [], risk, risk_param, randomize, uncertainty)
    use_jax = takes_fast_path(algo, env, loop)
    partial = out.parent / f".{out.name}.partial"
    agent = _resume_or_start(agent, partial, steps, resume, use_jax)
    out.parent.mkdir(parents=True, exist_ok=True)
    checkpointed = bool(checkpoint_every or resume)
    if checkpointed:
        partial.mkdir(exist_ok=True)
        staging = partial
    else:
        staging = staging_folder(out.parent, f".{out.name}.training-")
    try:
        started, from_step = time.perf_counter(), int(agent.num_timesteps)
        agent = _train_agent(agent, steps, use_jax, staging, progress, checkpoint_every or None)
        elapsed = time.perf_counter() - started
        agent.save(staging)
        (staging / CHECKPOINT_FILE).unlink(missing_ok=True)  # the finished run folder holds no checkpoint
        replace_folder(staging, out)  # --out: the old run or the complete new one, never half
    except BaseException:
        if not checkpointed:  # a checkpointed run keeps its folder: --resume continues it
            shutil.rmtree(staging, ignore_errors=True)
        raise
    typer.echo(_trained_line(agent, algo, env, steps, elapsed, out, from_step))


def _trained_line(agent: Any, algo: str, env: str, asked: int, elapsed: float, out: Path, from_step: int = 0) -> str:
    """What the run did: the env steps it trained (and the number asked, where an on-policy
    agent's whole rollouts made them differ), the episodes it finished, their returns."""
    done = int(agent.num_timesteps)
    episodes = int(agent.metrics[-1]["episode"]) if agent.metrics else 0
    recent = [row["episode_return"] for row in agent.metrics[-10:]]
    mean_recent = sum(recent) / len(recent) if recent else float("nan")
    notes = ([f"{asked} asked, rounded up to whole rollouts"] if done != asked else []) + (
        [f"{done - from_step} of them in this run, resumed at step {from_step}"] if from_step else [])
    steps = f"{done} steps" + (f" ({'; '.join(notes)})" if notes else "")
    return (f"trained {algo} on {env} for {steps} in {elapsed:.1f} s ({(done - from_step) / elapsed:.0f} steps/s); "
            f"{episodes} episodes, mean return of the last {len(recent)} {mean_recent:.1f}; run folder {out}")


def _uncertainty_setting(algo: str, items: list[str] | None) -> dict[str, str]:
    """``--uncertainty`` as the ``uncertainty`` config field of the algorithms that have one."""
    import dataclasses

    from robustdrl.agents.base import agent_class

    if not items:
        return {}
    if "uncertainty" not in {f.name for f in dataclasses.fields(agent_class(algo).config_class)}:
        fail(f"--uncertainty is for the algorithms that train over an uncertainty set (m2td3, rarl), not {algo}")
    return {"uncertainty": " ".join(items)}


def _check_train_args(steps: int, seed: int, checkpoint_every: int, out: Path, overwrite: bool) -> None:
    from robustdrl import runs

    if not 0 < steps < INT_LIMIT:
        fail(f"--steps must be > 0 and < 2**31, got {steps}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    if checkpoint_every < 0:
        fail(f"--checkpoint-every must be >= 0, got {checkpoint_every}")
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a folder")
    if runs.is_run_folder(out) and not overwrite:
        fail(f"--out {out} already holds a run; pass --overwrite to replace it")


def _pin_cores(cores: int | None) -> None:
    if cores is None:
        return
    import os

    allowed = sorted(os.sched_getaffinity(0))
    if not 1 <= cores <= len(allowed):
        fail(f"--cores must be between 1 and {len(allowed)} (the cores this process may use), got {cores}")
    # Before the first JAX computation, so XLA's thread pool is created on the pinned cores.
    os.sched_setaffinity(0, allowed[:cores])


def _build_agent(algo: str, env: str, alpha: float, penalize: str, seed: int, config: str | None,
                 settings: list[str], risk: str | None = None, risk_param: float | None = None,
                 randomize: list[str] | None = None, uncertainty: list[str] | None = None) -> Any:
    """The agent to train; building it validates env id, action space, config name, overrides, the
    risk measure, its parameter (α or ``risk_param``), penalize and the randomisation before
    anything is written."""
    from robustdrl.agents.base import agent_class

    agent_cls = agent_class(algo)
    return agent_cls(env, alpha=alpha, penalize=penalize, seed=seed, config=config, risk=risk,
                     risk_param=risk_param, randomize=randomize or None,
                     **parse_overrides(settings), **_uncertainty_setting(algo, uncertainty))


def _resume_or_start(agent: Any, partial: Path, steps: int, resume: bool, use_jax: bool) -> Any:
    """The agent of the checkpoint in ``partial`` with ``--resume`` (checked to be this run), else
    ``agent``; a checkpoint left there is never discarded silently. On the fast path ``train_many``
    resumes (and checks) the checkpoint itself."""
    from robustdrl.checkpoint import read_checkpoint

    checkpoint = partial / CHECKPOINT_FILE
    if not checkpoint.exists():
        if resume:
            typer.echo(f"no checkpoint in {partial}: training from step 0", err=True)
        return agent
    if not resume:
        fail(f"{partial} holds a checkpoint of an interrupted run: pass --resume to continue it, "
             "or delete the folder to start again")
    _, meta = read_checkpoint(checkpoint)
    if use_jax or "fast" in meta:
        if not use_jax or "fast" not in meta:
            fail(f"the checkpoint in {partial} was written by the other loop; use the same --loop")
        return agent
    mismatch = _checkpoint_mismatch(agent.describe(), meta, steps)
    if mismatch:
        fail(f"the checkpoint in {partial} is of another run ({mismatch}); use that run's arguments, "
             "or delete the folder to start again")
    resumed = type(agent).from_checkpoint(checkpoint)
    resumed.config_name = agent.config_name
    typer.echo(f"resuming from the checkpoint at step {resumed.num_timesteps} in {partial}", err=True)
    return resumed


def _checkpoint_mismatch(wanted: dict[str, Any], meta: dict[str, Any], steps: int) -> str:
    from robustdrl.checkpoint import RUN_IDENTITY_KEYS, identity_mismatch

    run = meta.get("run", {})
    risks = [d["config"].get("risk", "mean_std") if isinstance(d.get("config"), dict) else None for d in (run, wanted)]
    if risks[0] != risks[1]:
        return f"--risk {risks[0]} there, {risks[1]} asked"
    mismatch = identity_mismatch(run, wanted, RUN_IDENTITY_KEYS)
    if mismatch:
        return mismatch
    total = meta.get("loop", {}).get("total_timesteps")
    if total != steps:
        return f"--steps {total} there, {steps} asked"
    return ""


# A resumed fast-path run without --checkpoint-every keeps checkpointing at this interval.
DEFAULT_FAST_CHECKPOINT_EVERY = 10_000


def _train_agent(agent: Any, steps: int, use_jax: bool, folder: Path, progress: bool,
                 checkpoint_every: int | None) -> Any:
    """Train on the chosen loop; the host loop logs (and checkpoints) into ``folder``."""
    if not use_jax:
        agent.learn(steps, progress_bar=progress, log_dir=folder, checkpoint_every=checkpoint_every)
        return agent
    from robustdrl.fastpath import train_many

    checkpoint = folder / CHECKPOINT_FILE if checkpoint_every or (folder / CHECKPOINT_FILE).exists() else None
    result = train_many(agent.algo, agent.env_id, agent.config, seeds=[agent.seed], alphas=[agent.alpha],
                        penalize=agent.penalize, total_timesteps=steps, checkpoint=checkpoint,
                        checkpoint_every=checkpoint_every or DEFAULT_FAST_CHECKPOINT_EVERY, progress=progress,
                        randomize=agent.randomization or None)
    trained = result.to_agent(0)
    trained.config_name = agent.config_name
    write_tensorboard(folder, trained.metrics)
    return trained


def write_tensorboard(folder: Path, metrics: list[dict[str, Any]]) -> None:
    """TensorBoard events from metric rows (for runs trained inside one compiled program)."""
    from tensorboardX import SummaryWriter

    with SummaryWriter(str(folder / "tb")) as writer:
        for row in metrics:
            writer.add_scalar("rollout/episode_return", row["episode_return"], row["step"])


def _axes_from_options(param: list[str], values: str | None, set_name: str | None, points: int,
                       env_id: str) -> tuple[dict[str, list[float]], str]:
    """The grid's axes and a file label: ``--param NAME --values V``, ``--param NAME=V`` (repeatable)
    or ``--set-name NAME`` (``--points`` values per dimension)."""
    from robustdrl.envs import make_env
    from robustdrl.envs.params import get_uncertainty_set
    from robustdrl.evaluation import parse_param_specs, parse_values

    if set_name is not None:
        if param or values is not None:
            fail("--set-name replaces --param and --values; give one or the other")
        chosen = get_uncertainty_set(set_name, env_id)
        env = make_env(env_id)
        try:
            chosen.check(env.family, env_id)
        finally:
            env.close()
        return chosen.grid(points), chosen.name
    if len(param) == 1 and "=" not in param[0]:
        if values is None:
            fail("--param needs --values (start:stop:count, e.g. 0.5:2.0:16, or a comma list)")
        return {param[0]: parse_values(values)}, param[0]
    if values is not None:
        fail("--values goes with a single --param NAME; with several, write --param NAME=VALUES each")
    axes = parse_param_specs(param)
    return axes, "-".join(axes)


def _default_target(run: str, label: str) -> Path:
    if run.startswith("pretrained:"):  # not inside the package: a file in the working directory
        return Path("evaluation") / f"{run.removeprefix('pretrained:').replace('/', '-')}-{label}.csv"
    return Path(run) / "evaluation" / f"{label}.csv"


def _print_grid_summary(agent: Any, table: Any, axes: dict[str, list[float]], target: Path, json_: bool) -> None:
    from robustdrl.evaluation import coordinate_columns, summarize, summarize_curves

    summary, curves = summarize(table), summarize_curves(table)
    if json_:
        typer.echo(json.dumps({"values": json.loads(summary.to_json(orient="records")),
                               "curves": json.loads(curves.to_json(orient="records")), "out": str(target)}))
        return
    coords = coordinate_columns(table)
    columns = [*coords, "episodes", "mean", "std", "ci_low", "ci_high", "iqm", "normalized_mean"]
    typer.echo(f"{agent.env_id} {agent.algo} {risk_text(agent)} penalize={agent.penalize}: "
               f"return against {' x '.join(axes)}")
    typer.echo(summary[columns].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    curve = curves.iloc[0]
    if coords == ["value"]:
        where = f"{next(iter(axes))}={curve['worst_value']:g}"
    else:
        where = ", ".join(f"{c}={curve[f'worst_{c}']:g}" for c in coords)
    typer.echo(f"worst case {curve['worst_mean']:.2f} at {where}; average over the grid {curve['mean_over_grid']:.2f}")
    typer.echo(f"wrote {len(table)} rows to {target}")


@app.command()
def evaluate(
    run: Annotated[str, typer.Argument(help="Run folder, or a shipped model pretrained:NAME (see `robustdrl pretrained`).")],
    episodes: Annotated[int | None, typer.Option(
        help="Episodes per value (>= 1; default 20, and the field's protocol's 30 with --set-name).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the first episode; episode i uses seed + i.")] = 0,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    param: Annotated[list[str] | None, typer.Option(
        "--param", "--axis",
        help="Physics parameter to perturb, e.g. pole_length (with --values); or NAME=VALUES, repeatable: "
             "the product of all is evaluated. NAME may also be an action or observation perturbation: "
             "action_noise, action_replace_prob, action_mix, adversary_mix, adversary_replace_prob, obs_noise, "
             "obs_uniform, obs_attack, obs_attack_mad (robustdrl.perturb).")] = None,
    values: Annotated[str | None, typer.Option(help="start:stop:count (inclusive linspace) or a comma list.")] = None,
    set_name: Annotated[str | None, typer.Option(help="A named uncertainty set (see `robustdrl params ENV --sets`).")] = None,
    points: Annotated[int, typer.Option(help="Grid values per dimension of --set-name (>= 2).")] = 10,
    loop: Annotated[str, typer.Option(
        help="gymnasium (the default: the episodes shipped figures were measured on), jax (JAX-native envs) or auto.")] = "gymnasium",
    out: Annotated[Path | None, typer.Option(
        help="CSV file for the tidy per-episode table (with --param or --set-name); default RUN/evaluation/LABEL.csv, "
             "or evaluation/NAME-LABEL.csv in the working directory for a pretrained:NAME.")] = None,
    workers: Annotated[int, typer.Option(help="Processes sharing a --set-name grid (the same episodes as one).")] = 1,
    adversary: Annotated[str | None, typer.Option(
        help="The trained action adversary of adversary_mix and adversary_replace_prob: an NR-MDP or PR-MDP run "
             "folder or pretrained:NAME (default: an NR-MDP or PR-MDP run's own).")] = None,
) -> None:
    """Evaluate a run at nominal physics, or over a grid of perturbed physics with --param or --set-name.

    --param (or --axis) also takes the action and observation perturbations, alone or beside
    physics parameters: --axis action_noise=0:0.3:4 --axis torso_mass_scale=0.5:2:4.

    A --set-name grid is the robust-RL field's protocol (M2TD3: 10 points per dimension, both ends
    included, 30 episodes per point, the default there): the command prints the worst case and
    the average over it. Every argument is checked before the model is loaded."""
    if episodes is None:
        episodes = 30 if set_name is not None else 20
    if episodes < 1:
        fail(f"--episodes must be >= 1, got {episodes}")
    if workers < 1 or (workers > 1 and set_name is None):
        fail(f"--workers must be >= 1 and goes with --set-name, got {workers}")
    if seed < 0:
        fail(f"--seed must be >= 0, got {seed}")
    if points < 2:
        fail(f"--points (grid values per dimension of --set-name) must be >= 2, got {points}")
    check_run_exists(run)
    if adversary is not None:
        if not any(p.split("=", 1)[0] in ("adversary_mix", "adversary_replace_prob") for p in param or []):
            fail("--adversary goes with an --axis adversary_mix=... or adversary_replace_prob=...")
        check_run_exists(adversary)
    if set_name is not None:
        from robustdrl.envs.params import get_uncertainty_set

        get_uncertainty_set(set_name)  # an unknown name fails here, before the model loads
    from robustdrl.evaluation import evaluate_robustness, uses_jax
    from robustdrl.runs import atomic_write_text

    param = param or []
    if not param and set_name is None:
        if values is not None or out is not None:
            fail("--values and --out need --param or --set-name")
        agent = load_policy(run)
        result = agent.evaluate(episodes=episodes, seed=seed)
        if json_:
            typer.echo(json.dumps(result))
        else:
            typer.echo(f"{result['env']} {result.get('algo', '')} {risk_text(agent)}: "
                       f"mean return {result['mean']:.2f} +- {result['std']:.2f} over {episodes} episodes")
        return
    if out is not None and out.is_dir():
        fail(f"--out {out} is a folder; give a CSV file name")
    agent = load_policy(run)
    if agent.env_id is None:
        fail(f"{run} does not record an env id")
    axes, label = _axes_from_options(param, values, set_name, points, agent.env_id)
    uses_jax(agent, agent.env_id, loop)  # a bad --loop fails before any episode
    # Every name and value is checked before an episode runs; the table is written only when complete.
    if workers > 1:
        from robustdrl.protocol import evaluate_on_set

        table = evaluate_on_set(run, set_name, points, episodes=episodes, seed=seed, loop=loop, workers=workers)
    else:
        table = evaluate_robustness(agent, agent.env_id, axes, episodes=episodes, seed=seed, loop=loop,
                                    adversary=load_policy(adversary) if adversary is not None else None)
    target = out if out is not None else _default_target(run, label)
    atomic_write_text(target, table.to_csv(index=False))
    _print_grid_summary(agent, table, axes, target, json_)


@app.command()
def search(
    run: Annotated[str, typer.Argument(help="Run folder, or a shipped model pretrained:NAME.")],
    set_name: Annotated[str | None, typer.Option(help="A named uncertainty set (see `robustdrl params ENV --sets`).")] = None,
    bounds: Annotated[list[str] | None, typer.Option(help="Or the set's box: NAME=LOW:HIGH (repeatable).")] = None,
    budget: Annotated[int, typer.Option(help="Episodes the search may spend (> 0).")] = 2000,
    episodes_per_candidate: Annotated[int, typer.Option(help="Episodes per candidate, the same seeds for all (>= 1).")] = 10,
    fresh_episodes: Annotated[int, typer.Option(help="Episodes (other seeds) re-estimating the worst points (>= 2).")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the search and of its first episode (>= 0).")] = 0,
    loop: Annotated[str, typer.Option(help="auto, jax (JAX-native envs) or gymnasium.")] = "auto",
    out: Annotated[Path | None, typer.Option(help="JSON file for the result (default evaluation/...-search-SET.json).")] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Search an uncertainty set for the physics minimising the expected return (differential evolution,
    common random numbers), beside the worst point of a grid of the same budget."""
    if budget <= 0:
        fail(f"--budget must be > 0, got {budget}")
    if (set_name is None) == (not bounds):
        fail("give either --set-name NAME or --bounds NAME=LOW:HIGH (repeatable)")
    if out is not None and out.is_dir():
        fail(f"--out {out} is a folder; give a JSON file name")
    check_run_exists(run)
    from robustdrl.runs import atomic_write_json
    from robustdrl.search import parse_bounds, worst_case_search

    chosen: Any = set_name if set_name is not None else parse_bounds(bounds or [])
    agent = load_policy(run)
    result = worst_case_search(agent, chosen, budget=budget, episodes_per_candidate=episodes_per_candidate,
                               seed=seed, fresh_episodes=fresh_episodes, loop=loop)
    target = out if out is not None else _default_target(run, f"search-{result.set_name}").with_suffix(".json")
    data = {"run": run, "algo": agent.algo, "alpha": agent.alpha, "risk": agent.risk, "penalize": agent.penalize,
            **result.to_dict()}
    atomic_write_json(target, data)
    if json_:
        typer.echo(json.dumps({k: v for k, v in data.items() if k != "history"}))
        return
    where = ", ".join(f"{k}={v:.4g}" for k, v in result.params.items())
    grid_where = ", ".join(f"{k}={v:.4g}" for k, v in result.grid_params.items())
    typer.echo(f"{agent.env_id} {agent.algo} {risk_text(agent)} on {result.set_name}:")
    typer.echo(f"worst case found by search: {where}: mean return {result.fresh_mean:.2f} "
               f"[{result.fresh_ci[0]:.2f}, {result.fresh_ci[1]:.2f}] over {result.fresh_episodes} fresh episodes "
               f"({result.search_mean:.2f} on the search's seeds; {result.episodes} episodes, {result.candidates} candidates)")
    typer.echo(f"worst case on the grid:     {grid_where}: mean return {result.grid_fresh_mean:.2f} "
               f"[{result.grid_fresh_ci[0]:.2f}, {result.grid_fresh_ci[1]:.2f}] over {result.fresh_episodes} fresh episodes "
               f"({result.grid_mean:.2f} on the search's seeds; {result.grid_points}^{len(result.params)} points, "
               f"{result.grid_episodes} episodes)")
    by_grid = result.grid_mean < result.search_mean  # chosen on the search-time estimates, scored fresh
    chosen = "grid" if by_grid else "search"
    typer.echo(f"the worst case: the {chosen}'s point, scored {result.grid_fresh_mean if by_grid else result.fresh_mean:.2f} "
               f"on fresh episodes. It is chosen by the lower estimate on the search's seeds ("
               f"{min(result.grid_mean, result.search_mean):.2f} against {max(result.grid_mean, result.search_mean):.2f}), "
               f"not by the fresh scores: choosing the lower of two fresh scores would bias the worst case "
               f"downwards again, which the fresh episodes are there to avoid.")
    typer.echo(f"wrote {target}")


@app.command()
def params(
    env_id: Annotated[str, typer.Argument(help="Env id, e.g. CartPole-v1.")],
    sets: Annotated[bool, typer.Option("--sets", help="List the env's named uncertainty sets instead.")] = False,
) -> None:
    """List an env's perturbable physics parameters: name, default, valid range, unit."""
    from robustdrl.envs import param_specs

    specs = param_specs(env_id)
    if sets:
        _print_sets(env_id)
        return
    width = max(len("parameter"), *(len(s.name) for s in specs))
    ranges = [f"[{s.low:g}, {s.high:g}]" for s in specs]
    range_width = max(len("range"), *(len(r) for r in ranges))
    unit_width = max(len("unit"), *(len(s.unit) for s in specs))
    typer.echo(f"{'parameter':<{width}}  {'default':>7}  {'range':<{range_width}}  {'unit':<{unit_width}}  description")
    for spec, valid in zip(specs, ranges, strict=True):
        typer.echo(f"{spec.name:<{width}}  {spec.default:>7g}  {valid:<{range_width}}  {spec.unit:<{unit_width}}  {spec.description}")


def _bound_text(env_id: str, name: str, low: float, high: float) -> str:
    """A set's bound with its physical meaning: a scale's range in the field's units (kg, friction
    coefficient) and where the nominal physics lies."""
    from robustdrl.envs.params import field_unit, nominal_value

    text = f"{name} [{low:g}, {high:g}]"
    unit = field_unit(env_id, name)
    if unit != 1.0 or name.endswith("_scale"):
        what = "kg" if "mass" in name else "friction coefficient"
        text += f" (× the as-built {unit:.3g}: {low * unit:.3g} to {high * unit:.3g} {what})"
    nominal = nominal_value(env_id, name)
    if nominal is not None:
        text += f", nominal {nominal:g} {'inside' if low <= nominal <= high else 'OUTSIDE'} the set"
    return text


def _print_sets(env_id: str) -> None:
    from robustdrl.envs.params import uncertainty_sets

    found = uncertainty_sets(env_id)
    if not found:
        from robustdrl.envs.params import UNCERTAINTY_SETS

        fail(f"{env_id} has no named uncertainty sets; sets exist for "
             f"{', '.join(dict.fromkeys(s.env for s in UNCERTAINTY_SETS.values()))}")
    typer.echo("robustdrl's parameters are factors of the as-built model (MuJoCo) or physical values (classic control).")
    for chosen in found:
        typer.echo(f"{chosen.name} ({len(chosen.bounds)}-D; source: {chosen.source})")
        for name, low, high in chosen.bounds:
            typer.echo(f"  {_bound_text(env_id, name, low, high)}")


@app.command()
def plot(
    results: Annotated[list[Path], typer.Argument(help="Tidy results CSV file(s) from evaluate --param, or pretrained:NAME.")],
    out: Annotated[Path, typer.Option(help="Figure file (.png or .pdf).")] = Path("robustness.png"),
    normalize: Annotated[bool, typer.Option(help="Divide each curve by its maximum (the paper's normalised figures).")] = False,
    heatmap: Annotated[str | None, typer.Option(
        help="X,Y: a heatmap of mean return over two parameters of a multi-parameter grid, one panel per agent.")] = None,
) -> None:
    """Mean return against the perturbed parameter, one line per (algo, alpha, penalize), shaded 95% CI;
    or, with --heatmap X,Y, mean return over two parameters."""
    from robustdrl.plots import FIGURE_FORMATS, plot_heatmap, plot_robustness, read_results

    if out.suffix.lower() not in FIGURE_FORMATS:
        fail(f"--out {out} must end in .png or .pdf")
    if heatmap is not None and len(heatmap.split(",")) != 2:
        fail(f"--heatmap expects two parameter names X,Y, got {heatmap!r}")
    table = read_results(results)
    if heatmap is not None:
        x, y = (name.strip() for name in heatmap.split(","))
        plot_heatmap(table, out, x, y)
    else:
        plot_robustness(table, out, normalize=normalize)
    typer.echo(f"wrote {out} from {len(table)} episodes in {len(results)} file(s)")


@app.command()
def pretrained(
    experiment: Annotated[str | None, typer.Argument(help="Only this experiment's models (cartpole, acrobot).")] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object per model.")] = False,
    download: Annotated[bool, typer.Option(
        "--download", help="Fetch the models' weights (all, or the experiment's) into the user cache from "
        "ROBUSTDRL_MODELS_URL, checked by their SHA-256, for offline use; a checkout's own copies are used as they are.")] = False,
) -> None:
    """List the shipped pretrained models with their nominal returns (use them as pretrained:NAME)."""
    from robustdrl.pretrained import cache_dir, list_pretrained, pretrained_info

    names = list_pretrained(experiment)
    if experiment is not None and not names:
        fail(f"no pretrained models for experiment {experiment!r}; shipped: "
             f"{', '.join(sorted({n.split('/')[0] for n in list_pretrained()}))}")
    if download:
        from robustdrl.pretrained import download as fetch

        paths = fetch([experiment] if experiment else None, progress=True)
        typer.echo(f"{len(paths)} models ready (the cache: {cache_dir()})")
        return
    for name in names:
        entry = pretrained_info(name)
        run, nominal = entry["run"], entry["nominal"]
        if json_:
            typer.echo(json.dumps({"name": f"pretrained:{name}", "algo": run["algo"], "env": run["env_id"],
                                   "alpha": run["alpha"], "risk": run["config"].get("risk", "mean_std"),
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
    executor: Annotated[str, typer.Option(help="local: a process pool on this machine; ray: Ray tasks; inline: this process, unit after unit.")] = "local",
    workers: Annotated[int | None, typer.Option(help="Worker processes (local) or CPUs of a local Ray (default min(2, cores)).")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster address (with --executor ray); default: a local Ray.")] = None,
    quick: Annotated[bool, typer.Option(help="Run the file's quick: section (fewer seeds, values, steps).")] = False,
    tier: Annotated[str | None, typer.Option(help="Run a named tier of the file's tiers: section (e.g. cpu).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    only: Annotated[list[str] | None, typer.Option(help="Run only the cells whose id matches this glob (repeatable), e.g. '*__s2'; the rest stay pending.")] = None,
) -> None:
    """Train and evaluate every cell of an experiment; write cells/, results.csv, results.parquet.

    Exit code 1 when a cell failed (see failures.csv and cells/<id>/error.txt), 2 for a bad file.
    """
    from robustdrl.experiments.files import find_experiment

    find_experiment(experiment)  # a missing file is refused before the heavy imports
    from robustdrl.experiments import load_experiment, run_sweep

    spec = load_experiment(experiment, quick=quick, tier=tier)  # everything is checked before anything runs
    summary = run_sweep(spec, out, executor=executor, workers=workers, address=address, progress=progress, only=only or ())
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


def _seed_list(items: list[str] | None) -> list[int]:
    """``--seeds 0,1 --seeds 2`` as [0, 1, 2] (the default seeds without any)."""
    if not items:
        return list(DEFAULT_SEEDS)
    seeds = []
    for part in (p.strip() for item in items for p in item.split(",")):
        if not part.isdigit():
            fail(f"--seeds expects non-negative integers (comma-separated or repeated), got {show(part)}")
        seeds.append(int(part))
    return seeds


@app.command()
def protocol(
    set_name: Annotated[str, typer.Argument(metavar="SET", help=f"The field's set: {', '.join(FIELD_SETS)}.")],
    results: Annotated[Path, typer.Option(
        help="Results folder: the studies' sweep folders and field_protocol/SET/ (grids, searches, table.md).")] = Path("results"),
    out: Annotated[Path, typer.Option(help="Folder of the tables' CSVs and heatmaps.")] = Path("docs/results/field_protocol"),
    page: Annotated[Path | None, typer.Option(
        help="Page receiving the tables between its markers (default: OUT.md beside OUT, where it exists).")] = None,
    episodes: Annotated[int | None, typer.Option(help="Episodes per grid point (>= 2; default M2TD3's 30).")] = None,
    workers: Annotated[int, typer.Option(help="Processes sharing each grid.")] = 1,
    only: Annotated[list[str] | None, typer.Option(help="Evaluate or search only this agent (its label; repeatable).")] = None,
    reference: Annotated[str | None, typer.Option(
        help="The agent scored 1 in the normalised scores (default: M2TD3, else TD3 + DR).")] = None,
    table_only: Annotated[bool, typer.Option("--table-only", help="Tabulate what is there; evaluate nothing.")] = False,
    search: Annotated[bool, typer.Option("--search", help="A worst-case search per agent and seed instead of the grid.")] = False,
    budget: Annotated[int, typer.Option(help="Episodes per search (with --search).")] = SEARCH_BUDGET,
    seeds: Annotated[list[str] | None, typer.Option(
        help=f"Training seeds to evaluate or search (comma-separated or repeated; default {','.join(map(str, DEFAULT_SEEDS))}).")] = None,
) -> None:
    """The field's protocol over a study: evaluate each trained agent and seed still missing on the
    set's grid (or search it), then write the tables, verdicts and heatmap (resumable)."""
    from robustdrl.field import run_field_protocol

    text = run_field_protocol(set_name, results, out, page, search=search, table_only=table_only, episodes=episodes,
                              workers=workers, only=only, reference=reference, budget=budget, seeds=_seed_list(seeds))
    typer.echo(text, nl=False)


REPRODUCIBLE = ("cartpole", "acrobot", "hopper", "walker2d", "halfcheetah", "cartpole_measures", "acrobot_measures", "pendulum")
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
    executor: Annotated[str, typer.Option(help="local, ray or inline.")] = "local",
    workers: Annotated[int | None, typer.Option(help="Worker processes / Ray CPUs.")] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster address (with --executor ray).")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    only: Annotated[list[str] | None, typer.Option(help="Run only the cells whose id matches this glob (repeatable), e.g. '*__s2'; the rest stay pending.")] = None,
) -> None:
    """The paper's experiment in one command: the shipped sweep, then its report (resumable)."""
    if experiment not in REPRODUCIBLE:
        fail(f"unknown experiment {experiment!r}; allowed: {', '.join(REPRODUCIBLE)}")
    from robustdrl.experiments import load_experiment, run_sweep
    from robustdrl.report import make_report

    spec = load_experiment(experiment, quick=quick, tier=tier)
    folder = out if out is not None else Path("results") / (f"{experiment}-{spec.tier}" if spec.tier else experiment)
    _print_projection(spec, folder, workers, only or ())
    if experiment in FULL_COST and spec.tier is None:
        typer.echo(f"note: the full {experiment} experiment is {FULL_COST[experiment]}; consider "
                   "--executor ray --address ADDR on a cluster, or --quick for a smaller study.", err=True)
    summary = run_sweep(spec, folder, executor=executor, workers=workers, address=address, progress=progress,
                        only=only or ())
    report_folder = make_report(folder)
    typer.echo(f"reproduce {experiment}{f' --tier {spec.tier}' if spec.tier else ''}: {summary.cells} cells in {summary.seconds:.0f} s; "
               f"report in {report_folder / 'report.md'}")
    if summary.failures:
        raise CellsFailed(f"{len(summary.failures)} of {summary.cells} cells failed; see {folder / 'failures.csv'} "
                          "(rerun the command to retry them)")


def _print_projection(spec: Any, folder: Path, workers: int | None, only: Sequence[str] = ()) -> None:
    """The projected wall time of the cells still to run, from measured per-step costs."""
    import os

    from robustdrl.experiments.cost import project
    from robustdrl.experiments.sweep import pending_cells, select_cells

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    selected = select_cells(spec, only)
    pending = {c.cell_id for c in pending_cells(spec, folder, only)}
    finished = {c.cell_id for c in selected if c.cell_id not in pending}
    projection = project(sorted(selected, key=lambda c: c.seed), workers or min(2, cores), cores=cores, finished=finished)
    typer.echo(f"{spec.name}{f' --tier {spec.tier}' if spec.tier else ''}: {projection.describe()}", err=True)


def run(argv: list[str] | None = None) -> int:
    """Run the command line and return its exit code: 2 with a one-line error for bad input, 130
    (SIGINT) or 143 (SIGTERM) when a signal stopped it, with nothing half-written left behind."""
    try:
        # SIGINT/SIGTERM stop the command at its next safe point (robustdrl.signals).
        with signals.stop_on_signals():
            # With standalone_mode=False a command's typer.Exit(code) comes back as the return value.
            code = app(args=argv, standalone_mode=False, prog_name="robustdrl")
        if isinstance(code, int):
            return code
    except signals.Interrupted as exc:
        given = sys.argv[1:] if argv is None else argv
        again = "with --resume " if given[:1] == ["train"] and "--resume" not in given else ""
        written = (f"; checkpoint written to {exc.checkpoint}: rerun the same command {again}to continue"
                   if exc.checkpoint else
                   "; no checkpoint was written (train with --checkpoint-every N to make a run resumable with --resume; "
                   "a sweep resumes its finished cells when rerun)")
        typer.echo(f"interrupted by {exc.name}{written}", err=True)
        return exc.exit_code
    except InvalidInputError as exc:
        # One line whatever the message quotes (a key or file name may hold a newline).
        typer.echo(f"error: {' '.join(str(exc).split())}", err=True)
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
    code = run()
    if code in signals.EXIT_CODES.values():
        # A signal may have stopped the command while a helper thread compiles (signals.responsive):
        # leave without waiting for it, or for XLA's teardown under it.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    main()
