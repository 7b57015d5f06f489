"""The fast path: whole training runs as one XLA program on JAX-native envs, vmapped over agents.

``train_many`` compiles env steps, replay (or rollouts), exploration and every update of a run
into a single jitted function and vmaps it over seeds × α × penalize modes, so a sweep costs one
compilation and runs as batched matmuls. ``evaluate_many`` runs agents × parameter values ×
episodes in one program and returns the same tidy table as the Gymnasium evaluation.

Both paths run the same agent code. Each algorithm's file defines its run on a JAX-native env
(``native_program``: :func:`robustdrl.agents.qrdqn.native_program`, the soft actor-critic loop of
TQC and SAC in :func:`robustdrl.agents.actor_critic.native_program`,
:func:`robustdrl.agents.ppo.native_program`) from the step functions its Gymnasium host loop
calls — acting, the ε and learning-rate schedules, action rescaling, reward and observation
normalisation, the training phase or update. The off-policy algorithms share one loop
(:func:`robustdrl.agents.program.off_policy_program`), the on-policy ones another
(:func:`robustdrl.agents.program.on_policy_program`). This module is the driver: it compiles a
run, vmaps it over agents, runs it in chunks (progress bar, checkpoints, signals between them) and
evaluates agents in one program. Only the env (JAX-native instead of Gymnasium) and the random
streams (JAX keys inside the program) differ from the host loops.
"""

from __future__ import annotations

import functools
import itertools
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

import robustdrl.agents  # noqa: F401  (fills the registry the fast path asks)
from robustdrl import registry, signals
from robustdrl.agents.program import RunProgram
from robustdrl.envs.native import NativeEnv, make_native
from robustdrl.errors import InvalidInputError
from robustdrl.randomize import EpisodePhysics, Randomization, make_randomization
from robustdrl.risk import DEFAULT_RISK, check_risk_param, risk_params
from robustdrl.tables import result_table
from robustdrl.validation import (
    check_alpha,
    check_int,
    check_learns,
    check_penalize,
    check_seed,
    config_to_dict,
)


def _has_native_run(cls: type) -> bool:
    """Whether an agent class defines its run on a JAX-native env (``native_program`` and
    ``native_policy``, :class:`robustdrl.agents.base.Agent`)."""
    return getattr(cls, "native_program", None) is not None and getattr(cls, "native_policy", None) is not None


# Asked of the registry: an algorithm joins the fast path by defining its native run on its class.
FAST_ALGOS = tuple(name for name, cls in registry.ALGOS.items() if _has_native_run(cls))
# Where ``--loop auto`` and sweeps take the fast path. TQC, SAC and PPO run on it through
# ``train_many`` and ``train --loop jax``; auto keeps their host loops so that the shipped
# experiments' PPO cells (docs/results, pretrained models) are what ``reproduce`` recomputes.
AUTO_FAST_ALGOS = ("qrdqn",)
# The first chunk's agent-steps (agents vmapped together x env steps): small enough that control
# comes back to Python within about a second on any device. Later chunks are sized from the time
# the previous one took, to about CHUNK_SECONDS each: long enough that the calls cost nothing,
# short enough that a signal is answered at once. The sizes never change the numbers.
CHUNK_AGENT_STEPS = 1024
CHUNK_SECONDS = 0.5


@dataclass
class SweepResult:
    """Stacked states of every agent, their learning curves and the (seed, α, penalize) of each."""

    algo: str
    env_id: str
    config: Any
    config_name: str
    total_timesteps: int
    agents: list[AgentSpec]  # in stacking order
    states: Any  # pytree with a leading agent axis
    curve_steps: np.ndarray  # (n_phases,) env step at the end of each phase (rollout for PPO)
    curve_returns: np.ndarray  # (n_agents, n_phases) mean return of episodes ending in the phase (NaN if none)
    curve_episodes: np.ndarray  # (n_agents, n_phases) episodes ending in the phase
    env_params: dict[str, Any] = field(default_factory=dict)  # the training physics (nominal if empty)
    randomize: Randomization = Randomization()  # domain randomisation of the training physics
    # (n_agents,) env steps each agent had in the checkpoint the run resumed from (0: from scratch)
    resumed_from: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    # Every episode of the run (columns agent, env, index, return, length, time, metric/NAME), in
    # each agent's order: the rows of its metrics.csv.
    episode_log: dict[str, np.ndarray] = field(default_factory=dict)
    n_envs: int = 1  # envs per agent (PPO's n_envs): an episode's env step is its per-env index x n_envs

    def state(self, index: int) -> Any:
        return jax.tree.map(lambda x: x[index], self.states)

    def to_agent(self, index: int):
        """Agent ``index`` as an instance of its algorithm's class, ready to save or evaluate."""
        from robustdrl.agents.base import agent_class

        spec = self.agents[index]
        agent = agent_class(self.algo)(self.env_id, alpha=spec.alpha, penalize=spec.penalize,
                                       seed=spec.seed, config=self.config, env_params=self.env_params,
                                       randomize=self.randomize or None)
        agent.config_name = self.config_name
        agent.state = self.state(index)
        agent.num_timesteps = int(self.curve_steps[-1]) if len(self.curve_steps) else 0
        agent.metrics = self._metrics_rows(agent, index)
        agent.trained_loop = "jax"
        return agent

    def _metrics_rows(self, agent: Any, index: int) -> list[dict[str, Any]]:
        """Agent ``index``'s episodes as the host loop logs them: one row per episode."""
        log = self.episode_log
        if not log:
            return []
        rows = np.flatnonzero(log["agent"] == index)
        names = [name[len("metric/"):] for name in log if name.startswith("metric/")]
        metrics_rows = []
        for episode, row in enumerate(rows, start=1):
            step = int(log["index"][row]) * self.n_envs
            last = {name: float(log[f"metric/{name}"][row]) for name in names}
            metrics_rows.append(agent.metrics_row(
                step=step, episode=episode, episode_return=float(log["return"][row]),
                episode_length=int(log["length"][row]), last_metrics=last,
                exploration=agent.logged_exploration(step - self.n_envs, self.total_timesteps, last),
                time=float(log["time"][row])))
        return metrics_rows


# ----------------------------------------------------------------------------------------------
# Each algorithm's run and evaluation policy, defined in its own file
# ----------------------------------------------------------------------------------------------

def _algorithm_class(algo: str) -> Any:
    """``algo``'s agent class, whose ``native_program`` gives its run (a RunProgram) and
    ``native_policy`` its evaluation policy ((state, obs) -> env action)."""
    cls = registry.agent_class(algo)
    if not _has_native_run(cls):
        raise InvalidInputError(f"the fast path supports algo {', '.join(FAST_ALGOS)}; got {algo!r}")
    return cls


def _policy(algo: str, env: NativeEnv, config: Any) -> Callable[[Any, jax.Array], jax.Array]:
    """(agent state, one observation) -> the evaluation policy's env action."""
    return _algorithm_class(algo).native_policy(env, config)


def _make_run(algo: str, env: NativeEnv, config: Any, total_timesteps: int,
              episode_physics: EpisodePhysics | None = None) -> RunProgram:
    physics = episode_physics or EpisodePhysics(env)
    return _cached_run(algo, env.env_id, config, total_timesteps, physics.randomization, physics.base)


@functools.lru_cache(maxsize=32)
def _cached_run(algo: str, env_id: str, config: Any, total_timesteps: int, randomization: Randomization,
                base: tuple[tuple[str, float], ...]) -> RunProgram:
    """One RunProgram per run description, so that a later call with the same one (the next group
    of a sweep, a resumed run, evaluation's agents) reuses its compiled programs (:func:`_compiled`)."""
    env = make_native(env_id)
    return _algorithm_class(algo).native_program(env, config, total_timesteps,
                                                  EpisodePhysics(env, randomization, base))


@functools.lru_cache(maxsize=32)
def _compiled(program: RunProgram) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any] | None]:
    """The jitted ``start``, chunk and tail programs of ``program`` (traced once per program and shape)."""
    capacity = max(end - first for first, end, _ in program.segments)
    tail = None if program.tail is None else jax.jit(jax.vmap(program.tail, in_axes=(0, None)), donate_argnums=0)
    # The carry (replay buffer included) is donated: a chunk updates it in place instead of copying.
    return jax.jit(_vmapped_start(program)), jax.jit(_vmapped_chunk(program, capacity), donate_argnums=0), tail


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


class AgentSpec(NamedTuple):
    """One agent of a fast-path run: its seed, its α (the risk measure's parameter) and penalize mode."""

    seed: int
    alpha: float
    penalize: str

    @classmethod
    def of(cls, value: Any) -> AgentSpec:
        """An AgentSpec, or a mapping with the keys ``seed``, ``alpha`` and ``penalize``, as an AgentSpec."""
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping) or set(value) != {"seed", "alpha", "penalize"}:
            raise InvalidInputError(f"an agent is an AgentSpec or {{'seed', 'alpha', 'penalize'}}, got {value!r}")
        return cls(value["seed"], value["alpha"], value["penalize"])


def agent_grid(seeds: Sequence[int], alphas: Sequence[float], penalize: str | Sequence[str],
               risk: str = DEFAULT_RISK) -> list[AgentSpec]:
    """Agents penalize-major, then α (the parameter of measure ``risk``), then seed."""
    modes = [penalize] if isinstance(penalize, str) else list(penalize)
    if not seeds or not alphas or not modes:
        raise InvalidInputError("seeds, alphas and penalize modes must be non-empty")
    check = check_alpha if risk == DEFAULT_RISK else (lambda a: check_risk_param(risk, a))
    return [AgentSpec(check_seed(s), check(a), check_penalize(m)) for m, a, s in itertools.product(modes, alphas, seeds)]


def train_many(
    algo: str,
    env_id: str,
    config: str | Any | None = None,
    seeds: Sequence[int] = (0,),
    alphas: Sequence[float] = (0.0,),
    penalize: str | Sequence[str] = "both",
    total_timesteps: int = 50_000,
    env_params: dict[str, Any] | None = None,
    agents: Sequence[AgentSpec | Mapping[str, Any]] | None = None,
    group_size: int | None = None,
    checkpoint: str | Path | None = None,
    checkpoint_every: int | None = None,
    risk: str | None = None,
    progress: bool = False,
    randomize: Any = None,
    chunked: bool = True,
    **overrides: Any,
) -> SweepResult:
    """Train every (seed, α, penalize) combination in one jitted, vmapped program.

    Args:
      algo: one of :data:`FAST_ALGOS` (``qrdqn``, ``tqc``, ``sac``, ``td3``, ``m2td3``, ``rarl``, ``nrmdp``, ``ppo``).
      env_id: a JAX-native env (``CartPole-v1``, ``Acrobot-v1``, ``Pendulum-v1``; see
        :mod:`robustdrl.envs.native`): discrete for QR-DQN, continuous for TQC/SAC, either for PPO.
      config: a named config or config instance, as for the agent classes.
      seeds: the grid's seeds; agents are ordered penalize-major, then α, then seed.
      alphas: the grid's α values. SAC and PPO have no return distribution: α must be 0.
      penalize: the grid's penalize modes (recorded, not used, for SAC and PPO).
      agents: an explicit list of :class:`AgentSpec` (or mappings with its three keys) instead of the grid.
      risk: the risk measure of QR-DQN and TQC (the config's ``risk`` field; ``mean_std`` by
        default), shared by all agents of the call; ``alphas`` are then its parameters (β, η).
      total_timesteps: env steps per agent.
      env_params: training physics (nominal by default).
      group_size: how many agents run side by side in the vmapped program; groups of that size
        then run one after another through the same compiled program (a smaller last group
        compiles once more). None: all agents at once, the right choice on a GPU. On a CPU, where
        vmapping buys no parallelism, 1 is fastest for networks whose per-agent working set
        (weights, Adam moments, replay) overflows the cache when many agents are interleaved:
        the 25-agent CartPole sweep trains about 15% faster than with 13 agents vmapped per core
        (see ``bench/sweep_cartpole.py``). An agent's numbers do not depend on the group it ran in
        beyond float rounding.
      checkpoint: a file to checkpoint the run in: the run goes in chunks of ``checkpoint_every``
        env steps (whole phases; rollouts for PPO), the loop's whole state written there after
        each. If the file exists, the run resumes from it (after checking it is this run's) and
        ends with the numbers of an uninterrupted run.
      progress: show a progress bar (tqdm) of env steps per agent.
      randomize: domain randomisation (:mod:`robustdrl.randomize`): the physics of each episode
        drawn inside the compiled program, with the same draws as the host loop's for each seed.

    ``chunked=False`` runs each group as one compiled program instead (no progress bar, no
    checkpoint, a signal answered only when it ends; the same numbers): the reference the chunked
    driver is measured and tested against.

    The program runs in chunks of about :data:`CHUNK_SECONDS` each (the first of
    :data:`CHUNK_AGENT_STEPS` agent-steps), one compiled program for every chunk size, so that
    control comes back to Python between them (the progress bar, checkpoints, and SIGINT/SIGTERM within
    :func:`robustdrl.signals.stop_on_signals`); chunking does not change the numbers.
    """
    total_timesteps = check_int(total_timesteps, "total_timesteps", 1)
    env, cls, config_name, config = _fast_config(algo, env_id, config, risk, overrides)
    risk = getattr(config, "risk", DEFAULT_RISK)
    agents = _fast_agents(cls, algo, [AgentSpec.of(a) for a in agents] if agents is not None
                          else agent_grid(seeds, alphas, penalize, risk))
    group_size = check_int(group_size, "group_size", 1, optional=True)
    physics = env.physics(**(env_params or {}))
    randomization = make_randomization(randomize, env.family, env_id)
    base = tuple(env.family.validate(env_params or {}, env_id).items())
    program = _make_run(algo, env, config, total_timesteps, EpisodePhysics(env, randomization, base))
    check_learns(total_timesteps, getattr(config, "learning_starts", None), algo)  # after the arguments' own checks
    keys = jnp.stack([jax.random.PRNGKey(a.seed) for a in agents])
    params = [risk_params(a.alpha, a.penalize, risk) for a in agents]
    inputs = (keys, jnp.stack([r.alpha_train for r in params]), jnp.stack([r.alpha_test for r in params]))
    size = len(agents) if group_size is None else group_size
    groups = [slice(i, i + size) for i in range(0, len(agents), size)]
    every = None if checkpoint is None else _check_checkpoint_every(checkpoint_every, program)
    identity = {"algo": algo, "env_id": env_id, "env_params": dict(env_params or {}),
                "config": config_to_dict(config), "agents": [a._asdict() for a in agents], "total_timesteps": total_timesteps,
                "group_size": size, **({"randomize": randomization.to_json()} if randomization else {})}
    target = None if checkpoint is None else _Checkpoint(Path(checkpoint), every, identity)
    if not chunked:
        if target is not None:
            raise InvalidInputError("a checkpoint needs the chunked run (chunked=True)")
        outputs, resumed = _one_shot_run(program, inputs, physics, groups), np.zeros(len(groups), np.int64)
    else:
        bar = _progress_bar(progress, program, algo, env_id, len(agents), len(groups))
        try:
            outputs, resumed = _run_in_chunks(program, inputs, physics, groups, target, bar)
        finally:
            if bar is not None:
                bar.close()
    states = jax.block_until_ready(jax.tree.map(lambda *parts: jnp.concatenate(parts), *[o[0] for o in outputs]))
    returns, episodes = (np.concatenate([o[1][i] for o in outputs]) for i in (0, 1))
    steps = program.steps if program.tail is None else np.append(program.steps, program.total_steps)
    return SweepResult(algo, env_id, config, config_name, total_timesteps, agents, states, steps,
                       np.asarray(returns, np.float64), np.asarray(episodes), dict(env_params or {}),
                       randomization, np.repeat(resumed, [len(range(*g.indices(len(agents)))) for g in groups]),
                       _joined_logs([o[2] for o in outputs], [g.start for g in groups]), program.n_envs)


def _joined_logs(logs: list[dict[str, np.ndarray]], offsets: list[int]) -> dict[str, np.ndarray]:
    """The groups' episode logs as one, with agent indices over the whole sweep."""
    logs = [{**log, "agent": log["agent"] + offset} for log, offset in zip(logs, offsets, strict=True) if log]
    return {name: np.concatenate([log[name] for log in logs]) for name in logs[0]} if logs else {}


def _fast_config(algo: str, env_id: str, config: Any, risk: str | None, overrides: dict[str, Any]
                 ) -> tuple[NativeEnv, Any, str, Any]:
    """The JAX-native env, the algorithm's agent class, and the config (named or given, with the
    risk measure and overrides) — each refused as the agent classes refuse it."""
    from robustdrl.agents.base import agent_class
    from robustdrl.validation import replace_config, resolve_named_config

    if algo not in FAST_ALGOS:
        raise InvalidInputError(f"the fast path supports algo {', '.join(FAST_ALGOS)}; got {algo!r}")
    env = make_native(env_id)
    cls = agent_class(algo)
    cls.check_spaces(*native_spaces(env), env_id)  # the class's own check, as on the host loop
    config_name, base = resolve_named_config(config, cls.named_configs, cls.config_class, cls.default_config_name(env_id))
    if risk is not None and getattr(cls, "uses_risk", True):
        overrides = {**overrides, "risk": risk}
    elif risk not in (None, DEFAULT_RISK):
        raise InvalidInputError(f"{algo} has no return distribution: risk measures need qrdqn or tqc, got {risk!r}")
    return env, cls, config_name, (replace_config(base, overrides) if overrides else base)


def native_spaces(env: NativeEnv) -> tuple[gym.Space, gym.Space]:
    """The Gymnasium observation and action spaces of a JAX-native env."""
    observation = gym.spaces.Box(-np.inf, np.inf, (env.obs_dim,), np.float32)
    if env.discrete:
        return observation, gym.spaces.Discrete(env.n_actions)
    return observation, gym.spaces.Box(env.action_low, env.action_high, (env.action_dim,), np.float32)


def _fast_agents(cls: Any, algo: str, agents: list[AgentSpec]) -> list[AgentSpec]:
    """The agents checked as the agent classes check them (TQC refuses ``penalize="test"``; SAC
    and PPO have no α), recorded as the sweep records them."""
    for spec in agents:
        cls.valid_penalize(spec.penalize)
    if not getattr(cls, "uses_risk", True):
        if any(a.alpha != 0 for a in agents):
            raise InvalidInputError(f"{algo} has no return distribution to penalise: alphas must be [0]")
        agents = [a._replace(penalize="none") for a in agents]
    return agents


def _vmapped_start(program: RunProgram):
    def start(keys, alpha_train, alpha_test, physics):
        # Initial states one agent at a time: XLA:CPU (jaxlib 0.10) can deadlock when two batched
        # QR decompositions (PPO's orthogonal initialisation vmapped over several agents; 8 hang)
        # run concurrently in one program. Initialisation is a negligible part of a run.
        states = jax.lax.map(lambda xs: program.init(*xs), (keys, alpha_train, alpha_test))
        return jax.vmap(program.begin, in_axes=(0, 0, 0, 0, None))(states, keys, alpha_train, alpha_test, physics)

    return start


def _vmapped_chunk(program: RunProgram, capacity: int):
    """``chunk(carry, first, count, physics, train)``: phases ``first .. first + count - 1`` of every
    agent, ``count`` and ``train`` traced values (``count`` at most ``capacity``), so that one
    compiled program serves every chunk size and both segments (a separate program for the short
    warm-up segment would cost as much compilation as the rest). The curves come back padded to
    ``capacity`` phases."""

    def chunk(carry, first, count, physics, train):
        def body(i, state):
            carry, curve = state
            carry, point = program.phase(carry, first + i, physics, train)
            return carry, jax.tree.map(lambda column, value: column.at[i].set(value), curve, point)

        shapes = jax.eval_shape(lambda c: program.phase(c, first, physics, train)[1], carry)
        curve = jax.tree.map(lambda shape: jnp.zeros((capacity, *shape.shape), shape.dtype), shapes)
        return jax.lax.fori_loop(0, count, body, (carry, curve))

    return jax.vmap(chunk, in_axes=(0, None, None, None, None))


def _one_shot_program(program: RunProgram):
    """A whole group's run as one compiled program, each segment one pass of the chunk body, then
    the tail: the reference that the chunked driver is tested against (same numbers). The
    segments' bounds and ``train`` are arguments, not constants, so that XLA compiles the body as
    the chunk program has it."""
    start = _vmapped_start(program)
    capacity = max(end - first for first, end, _ in program.segments)
    chunk = _vmapped_chunk(program, capacity)

    def group(keys, alpha_train, alpha_test, physics, firsts, counts, trains):
        carry = start(keys, alpha_train, alpha_test, physics)
        curves = []
        for i, (first, end, _) in enumerate(program.segments):
            carry, curve = chunk(carry, firsts[i], counts[i], physics, trains[i])
            curves.append(jax.tree.map(lambda column, n=end - first: column[:, :n], curve))
        tail = None
        if program.tail is not None:
            carry, tail = jax.vmap(program.tail, in_axes=(0, None))(carry, physics)
        return carry[0], jax.tree.map(lambda *parts: jnp.concatenate(parts, axis=1), *curves), tail

    bounds = np.array([(first, end - first) for first, end, _ in program.segments], np.int32)
    trains = np.array([train for _, _, train in program.segments])
    return functools.partial(jax.jit(group), firsts=bounds[:, 0], counts=bounds[:, 1], trains=trains)


def _one_shot_run(program: RunProgram, inputs: tuple, physics: Any, groups: list[slice]) -> list[Any]:
    """Every group through :func:`_one_shot_program`, as :func:`_run_in_chunks` returns them."""
    run = _one_shot_program(program)
    outputs = []
    for group in groups:
        state, (returns, episodes, record), tail = run(*(x[group] for x in inputs), physics)
        log = _EpisodeLog(len(range(*group.indices(len(inputs[0])))), program.n_envs)
        log.add(record, 0, len(program.steps), program.steps_per_phase // program.n_envs)
        curves = [(np.asarray(returns), np.asarray(episodes))]
        if tail is not None:
            tail = jax.tree.map(lambda column: np.asarray(column)[:, None], tail)
            curves.append(log.curve_point(tail))
            log.add(tail, int(program.steps[-1]) // program.n_envs, 1, program.tail_steps)
        outputs.append((state, _joined(curves), log.columns()))
    return outputs


def _check_checkpoint_every(checkpoint_every: Any, program: RunProgram) -> int:
    """Phases per chunk: the checkpoint interval in env steps, in whole phases (rollouts for PPO)."""
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every <= 0:
        raise InvalidInputError(f"checkpoint_every must be an integer > 0 with a checkpoint, got {checkpoint_every!r}")
    return max(1, checkpoint_every // program.steps_per_phase)


class _ChunkSizer:
    """Phases per chunk: ``CHUNK_AGENT_STEPS`` worth at first, then scaled so that a chunk takes
    about ``CHUNK_SECONDS`` (at most 4x more per step; the chunk that compiles is not counted)."""

    def __init__(self, program: RunProgram, agents: int) -> None:
        self.phases = max(1, CHUNK_AGENT_STEPS // (agents * program.steps_per_phase))
        self.compiled = False

    def observe(self, phases: int, seconds: float) -> None:
        if not self.compiled:
            self.compiled = True
            return
        wanted = int(phases * CHUNK_SECONDS / max(seconds, 1e-6))
        self.phases = max(1, min(4 * self.phases, wanted))


def _chunk_bounds(program: RunProgram, start: int, sizer: _ChunkSizer):
    """``(first, end, train)`` chunks over the phases from ``start`` on, sized by ``sizer`` as the
    run goes; never across a segment's end."""
    for first, end, train in program.segments:
        low = max(first, start)
        while low < end:
            high = min(end, low + sizer.phases)
            yield low, high, train
            low = high


@dataclass
class _Checkpoint:
    """Where and how often (in phases) a chunked run writes its carry, and whose run it is."""

    path: Path
    every: int
    identity: dict[str, Any]


def _progress_bar(progress: bool, program: RunProgram, algo: str, env_id: str, agents: int, groups: int):
    if not progress:
        return None

    from tqdm.auto import tqdm

    return tqdm(total=program.total_steps * groups, desc=f"{algo} {env_id} x{agents} (jit)", unit="step",
                unit_scale=True, file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


class _EpisodeLog:
    """The episodes of one group of agents, read off the phases' records: per episode the agent,
    the env it ran in (PPO's ``n_envs``), its last step in that env, its return, its length, the
    training metrics then in force and the seconds of training when its chunk returned — what
    :meth:`SweepResult.to_agent` writes as ``metrics.csv`` rows."""

    def __init__(self, agents: int, n_envs: int, columns: dict[str, np.ndarray] | None = None,
                 last_end: np.ndarray | None = None, elapsed: float = 0.0) -> None:
        self.parts = [columns] if columns else []
        # The per-env step at which each (agent, env)'s latest episode ended: the next one's start.
        self.last_end = np.zeros((agents, n_envs), np.int64) if last_end is None else np.asarray(last_end, np.int64)
        self.n_envs = n_envs
        self.began = time.perf_counter() - elapsed

    def add(self, record: dict[str, Any], first: int, count: int, steps_per_phase: int) -> None:
        """The episodes in ``count`` phases of ``record`` (padded as a chunk's output), whose first
        step is the group's per-env step ``first`` + 1; ``steps_per_phase`` per env."""
        done = np.asarray(record["done"])[:, :count].reshape(len(self.last_end), -1, self.n_envs)
        returns = np.asarray(record["return"])[:, :count].reshape(done.shape)
        agent, step, env = np.nonzero(done)  # in the order the host loops log them: by step, then env
        order = np.lexsort((env, step, agent))
        agent, step, env = agent[order], step[order], env[order]
        index = first + step + 1
        lengths = np.empty(len(index), np.int64)
        for a, e in {(int(x), int(y)) for x, y in zip(agent, env, strict=True)}:
            rows = np.flatnonzero((agent == a) & (env == e))
            ends = index[rows]
            lengths[rows] = np.diff(np.concatenate([[self.last_end[a, e]], ends]))
            self.last_end[a, e] = ends[-1]
        phase = step // steps_per_phase
        columns = {"agent": agent.astype(np.int64), "env": env.astype(np.int64), "index": index.astype(np.int64),
                   "return": returns[agent, step, env].astype(np.float64), "length": lengths,
                   "time": np.full(len(index), round(time.perf_counter() - self.began, 3))}
        for name, values in record["metrics"].items():
            columns[f"metric/{name}"] = np.asarray(values)[:, :count][agent, phase].astype(np.float64)
        self.parts.append(columns)

    def columns(self) -> dict[str, np.ndarray]:
        """The episodes by agent, then in the order they ended (the same however the run was chunked)."""
        if not self.parts:
            return {}
        columns = {name: np.concatenate([part[name] for part in self.parts]) for name in self.parts[0]}
        order = np.lexsort((columns["env"], columns["index"], columns["agent"]))
        return {name: column[order] for name, column in columns.items()}

    def curve_point(self, record: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """A tail's (mean return, episodes) per agent, as one more point of the curves."""
        done = np.asarray(record["done"]).reshape(len(self.last_end), -1)
        returns = np.asarray(record["return"]).reshape(done.shape)
        episodes = done.sum(axis=1)
        with np.errstate(invalid="ignore"):
            mean = np.where(episodes > 0, (returns * done).sum(axis=1) / np.maximum(episodes, 1), np.nan)
        return mean.astype(np.float32)[:, None], episodes[:, None]


def _run_in_chunks(program: RunProgram, inputs: tuple, physics: Any, groups: list[slice],
                   checkpoint: _Checkpoint | None, bar: Any) -> tuple[list[Any], np.ndarray]:
    """Each group through one compiled chunk program, chunk after chunk, then its tail; between
    chunks, the progress bar, a checkpoint every ``checkpoint.every`` phases (an existing
    checkpoint of the same run is resumed), and :func:`robustdrl.signals.check` (a checkpoint
    first, on SIGINT as on SIGTERM). Returns the groups' outputs (states, curves, episode log's
    columns) and, per group, the env steps its agents resumed from."""
    start, chunk, tail = _compiled(program)
    outputs, position = [], None
    per_group = program.total_steps
    per_env = program.steps_per_phase // program.n_envs
    resumed = np.zeros(len(groups), np.int64)
    sizes = [len(range(*g.indices(len(inputs[0])))) for g in groups]
    if checkpoint is not None and checkpoint.path.exists():
        shapes = [jax.eval_shape(start, *(x[g] for x in inputs), physics) for g in groups]
        outputs, position = _read_fast_checkpoint(checkpoint.path, checkpoint.identity, shapes)
        resumed[:len(outputs)] = per_group
        if len(outputs) < len(groups) and position[3] > 0:
            resumed[len(outputs)] = int(program.steps[position[3] - 1])
    for index in range(len(outputs), len(groups)):
        group = groups[index]
        if position is not None:
            (carry, curves, log_state, next_phase), position = position, None
            log = _EpisodeLog(sizes[index], program.n_envs, *log_state)
        else:
            group_inputs = (*(x[group] for x in inputs), physics)
            carry, curves, next_phase = _executable(start, group_inputs)(*group_inputs), [], 0
            log = _EpisodeLog(sizes[index], program.n_envs)
        written = next_phase
        sizer = _ChunkSizer(program, sizes[index])
        for lo, hi, train in _chunk_bounds(program, next_phase, sizer):
            args = (carry, np.int32(lo), np.int32(hi - lo), physics, np.bool_(train))
            # Before the group's first chunk there is nothing of it to save: the last checkpoint stands.
            before = None if checkpoint is None or not curves else functools.partial(
                _write_fast_checkpoint, checkpoint, outputs, (carry, curves, log, lo))
            run_chunk = _executable(chunk, args, before)
            began = time.perf_counter()
            # Wait for the chunk: dispatched asynchronously, every chunk would be queued at once and
            # a signal answered only when the whole run had finished.
            carry, (returns, episodes, record) = jax.block_until_ready(run_chunk(*args))
            sizer.observe(hi - lo, time.perf_counter() - began)
            # Sliced on the host: a device slice of each new length would compile an op of its own.
            # Copied: a view would keep the chunk's whole padded output alive, chunk after chunk.
            curves.append(tuple(np.asarray(column)[:, :hi - lo].copy() for column in (returns, episodes)))
            log.add(record, lo * per_env, hi - lo, per_env)
            if bar is not None:
                bar.n = index * per_group + int(program.steps[hi - 1])
                bar.refresh()
            save = None if checkpoint is None else functools.partial(_write_fast_checkpoint, checkpoint, outputs,
                                                                     (carry, curves, log, hi))
            if save is not None and hi - written >= checkpoint.every:
                written = hi
                save()
            if signals.requested() is not None:
                signals.check(save)
        if tail is not None:
            carry, record = jax.block_until_ready(_executable(tail, (carry, physics))(carry, physics))
            record = jax.tree.map(lambda column: np.asarray(column)[:, None], record)  # as one phase
            curves.append(log.curve_point(record))
            log.add(record, int(program.steps[-1]) // program.n_envs, 1, program.tail_steps)
            if bar is not None:
                bar.n = (index + 1) * per_group
                bar.refresh()
        outputs.append((carry[0], _joined(curves), log.columns()))
    return outputs, resumed


_EXECUTABLES: dict[Any, Any] = {}


def _executable(jitted: Callable[..., Any], args: tuple, checkpoint: Callable[[], Any] | None = None) -> Any:
    """``jitted`` compiled for the shapes of ``args``, once per process: compiled ahead of the call
    on a helper thread (:func:`robustdrl.signals.compile_responsively`), so that a signal during
    compilation is answered at once, with a checkpoint of the state as it is."""
    leaves, structure = jax.tree.flatten(args)
    key = (jitted, structure, tuple((np.shape(x), str(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)) for x in leaves))
    if key not in _EXECUTABLES:
        if len(_EXECUTABLES) >= 64:
            _EXECUTABLES.clear()
        _EXECUTABLES[key] = signals.compile_responsively(jitted, *args, checkpoint=checkpoint)
    return _EXECUTABLES[key]


def _joined(curves: list[Any]) -> Any:
    return jax.tree.map(lambda *parts: np.concatenate(parts, axis=1), *curves)


def _write_fast_checkpoint(checkpoint: _Checkpoint, finished: list[Any], position: tuple) -> Path:
    from robustdrl.checkpoint import prefixed, write_checkpoint
    from robustdrl.runs import flatten_pytree

    carry, curves, log, next_phase = position
    arrays = {**prefixed(flatten_pytree(carry), "carry"), **prefixed(flatten_pytree(_joined(curves)), "curve"),
              **prefixed(log.columns(), "log"), "log_last_end": log.last_end}
    for i, output in enumerate(finished):
        arrays.update(prefixed(flatten_pytree(output[:2]), f"finished/{i}"))
        arrays.update(prefixed(output[2], f"finished/{i}/log"))
    write_checkpoint(checkpoint.path, arrays, {"fast": checkpoint.identity, "finished_groups": len(finished),
                                               "next_phase": next_phase,
                                               "elapsed": round(time.perf_counter() - log.began, 3)})
    return checkpoint.path


def _read_fast_checkpoint(path: Path, identity: dict[str, Any], carry_shapes: list[Any]) -> tuple[list[Any], tuple]:
    """The finished groups' outputs and the current group's (carry, curves, episode log's state,
    next phase), checked to belong to the run ``identity`` describes."""
    from robustdrl.checkpoint import (
        CheckpointError,
        identity_mismatch,
        read_checkpoint,
        restore_pytree,
        subtree,
    )

    arrays, meta = read_checkpoint(path)
    mismatch = identity_mismatch(meta.get("fast") or {}, identity)
    if mismatch:
        raise CheckpointError(f"checkpoint {path} is of another run ({mismatch}); delete it to train from step 0")
    try:
        done = int(meta["finished_groups"])
        finished = []
        for i in range(done):
            part = subtree(arrays, f"finished/{i}")
            curve = (np.asarray(part["1/0"]), np.asarray(part["1/1"]))
            finished.append((restore_pytree(subtree(part, "0"), carry_shapes[i][0], "agent states"), curve,
                             subtree(part, "log")))
        carry = restore_pytree(subtree(arrays, "carry"), carry_shapes[done], "loop state")
        curve = (np.asarray(arrays["curve/0"]), np.asarray(arrays["curve/1"]))
        log_state = (subtree(arrays, "log"), np.asarray(arrays["log_last_end"]), float(meta["elapsed"]))
        return finished, (carry, [curve], log_state, int(meta["next_phase"]))
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path} is incomplete ({exc}); delete it to train from step 0") from None


def _episode_fn(env: NativeEnv, policy: Callable[[Any, jax.Array], jax.Array]):
    """(agent state, physics, reset key) -> (return, length) of one whole episode, as a scan."""
    def one_episode(state, phys, key):
        env_state, obs = env.reset(key, phys)

        def body(carry, _):
            env_state, obs, done, total, length = carry
            env_state, obs, reward, terminated, truncated = env.step(env_state, policy(state, obs), phys)
            total = total + jnp.where(done, 0.0, reward)
            length = length + jnp.where(done, 0, 1)
            return (env_state, obs, done | terminated | truncated, total, length), None

        init = (env_state, obs, jnp.bool_(False), jnp.float32(0.0), jnp.int32(0))
        (_, _, _, total, length), _ = jax.lax.scan(body, init, None, length=env.max_episode_steps)
        return total, length

    return one_episode


def _points_fn(algo: str, env_id: str, config: Any):
    """(state, stacked physics, keys) -> (points, episodes) returns and lengths of one agent."""
    env = make_native(env_id)
    per_key = jax.vmap(_episode_fn(env, _policy(algo, env, config)), in_axes=(None, None, 0))
    return jax.vmap(per_key, in_axes=(None, 0, None))


@functools.lru_cache(maxsize=32)
def _points_program(algo: str, env_id: str, config: Any):
    """:func:`_points_fn` jitted, compiled once per agent kind."""
    return jax.jit(_points_fn(algo, env_id, config))


@functools.lru_cache(maxsize=32)
def _agents_program(algo: str, env_id: str, config: Any):
    """:func:`_points_fn` vmapped over stacked agent states and jitted, compiled once per agent kind."""
    return jax.jit(jax.vmap(_points_fn(algo, env_id, config), in_axes=(0, None, None)))


def evaluate_points(agent: Any, points: Sequence[dict[str, Any]], seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths (points, seeds) of one agent, episode ``j`` reset from ``PRNGKey(seeds[j])``
    at every physics point (each point: user-facing parameters, the others nominal)."""
    env = make_native(agent.env_id)
    physics = jax.tree.map(lambda *xs: jnp.stack(xs), *[env.physics(**p) for p in points])
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
    returns, lengths = _points_program(agent.algo, agent.env_id, agent.config)(agent.state, physics, keys)
    return np.asarray(returns, np.float64), np.asarray(lengths, np.int64)


def evaluate_many(result: SweepResult, param: str | None = None, values: Sequence[float] | None = None,
                  episodes: int = 20, seed: int = 0, env_params: dict[str, Any] | None = None):
    """Every agent × parameter value × episode in one program; the tidy table of the Gymnasium path.

    Episode ``i`` starts from ``reset(PRNGKey(seed + i))`` at every value and for every agent, so
    curves are compared on the same initial states.
    """
    import pandas as pd

    env = make_native(result.env_id)
    if param is None:
        values = [None]
        physics = jax.tree.map(lambda x: x[None], env.physics(**(env_params or {})))
    else:
        if values is None or len(values) == 0:
            raise InvalidInputError("evaluate_many needs a non-empty list of values")
        physics = env.physics_grid(param, list(values), **(env_params or {}))
    if not isinstance(episodes, int) or episodes < 1:
        raise InvalidInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    reset_keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(episodes)])
    returns, lengths = _agents_program(result.algo, result.env_id, result.config)(result.states, physics, reset_keys)
    returns, lengths = np.asarray(returns, np.float64), np.asarray(lengths, np.int64)  # (agents, values, episodes)
    axes = {param if param is not None else "nominal": [float(v) if v is not None else float("nan") for v in values]}
    risk = getattr(result.config, "risk", DEFAULT_RISK)
    tables = [result_table(result.env_id, {"algo": result.algo, "alpha": spec.alpha, "penalize": spec.penalize,
                                           "seed": spec.seed, "risk": risk}, axes, returns[a], lengths[a])
              for a, spec in enumerate(result.agents)]
    return pd.concat(tables, ignore_index=True)


__all__ = ["AUTO_FAST_ALGOS", "FAST_ALGOS", "AgentSpec", "SweepResult", "agent_grid", "evaluate_many", "evaluate_points", "train_many"]
