"""The shell shared by every agent: env resolution, the SB3-shaped face (learn / predict / save /
load), and the host training loop for off-policy agents on any Gymnasium env.

The algorithm files hold the mathematics as pure functions; the classes here only call them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import jax
import numpy as np

from robustdrl import runs
from robustdrl.configs import (
    check_alpha,
    check_penalize,
    config_to_dict,
    replace_config,
    resolve_named_config,
)
from robustdrl.errors import InvalidInputError, RunFolderError
from robustdrl.replay import ReplayBuffer, replay_add, replay_init, transitions_from_numpy
from robustdrl.risk import DEFAULT_RISK, check_risk_param, risk_measure

METRIC_FIELDS = ["step", "episode", "episode_return", "episode_length", "loss", "exploration", "time"]


# ----------------------------------------------------------------------------------------------
# Spaces <-> JSON
# ----------------------------------------------------------------------------------------------


def space_to_json(space: gym.Space) -> dict[str, Any]:
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.Box):
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        return {
            "type": "box",
            "shape": list(space.shape),
            "low": [x if math.isfinite(x) else None for x in low.ravel().tolist()],
            "high": [x if math.isfinite(x) else None for x in high.ravel().tolist()],
        }
    raise InvalidInputError(f"unsupported space {space}; robustdrl supports Discrete and Box")


def space_from_json(data: dict[str, Any]) -> gym.Space:
    try:
        if data["type"] == "discrete":
            return gym.spaces.Discrete(int(data["n"]))
        if data["type"] == "box":
            shape = tuple(int(x) for x in data["shape"])
            low = np.array([-np.inf if x is None else x for x in data["low"]], np.float32).reshape(shape)
            high = np.array([np.inf if x is None else x for x in data["high"]], np.float32).reshape(shape)
            return gym.spaces.Box(low, high, shape, np.float32)
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFolderError(f"config.json has a malformed space description ({exc})") from None
    raise RunFolderError(f"config.json has an unknown space type {data.get('type')!r}")


def resolve_env(env: str | gym.Env, env_params: dict[str, Any] | None = None) -> tuple[gym.Env, str | None]:
    """An env instance and its id, from an id (through :func:`robustdrl.envs.make_env`) or an instance."""
    from robustdrl.envs import make_env

    if isinstance(env, str):
        return make_env(env, **(env_params or {})), env
    if isinstance(env, gym.Env):
        spec = getattr(env, "spec", None)
        return env, (spec.id if spec is not None else None)
    raise InvalidInputError(f"env must be a Gymnasium env id or a gymnasium.Env, got {type(env).__name__}")


# ----------------------------------------------------------------------------------------------
# Base agent
# ----------------------------------------------------------------------------------------------


class Agent:
    """The SB3-shaped face shared by all agents. Subclasses set the class attributes and hooks."""

    algo: ClassVar[str]
    config_class: ClassVar[type]
    named_configs: ClassVar[dict[str, Any]]
    uses_risk: ClassVar[bool] = True  # False for agents without a distributional critic (SAC, PPO)
    policy_fields: ClassVar[tuple[str, ...]] = ()  # state fields the evaluation policy reads

    def __init__(
        self,
        env: str | gym.Env | None,
        alpha: float = 0.0,
        penalize: str = "both",
        seed: int = 0,
        config: str | Any | None = None,
        *,
        observation_space: gym.Space | None = None,
        action_space: gym.Space | None = None,
        env_params: dict[str, Any] | None = None,
        risk: str | None = None,
        risk_param: float | None = None,
        **overrides: Any,
    ) -> None:
        self.penalize = check_penalize(penalize)
        if risk is not None:
            if not self.uses_risk and risk != DEFAULT_RISK:
                raise InvalidInputError(f"{self.algo} has no return distribution: risk measures need qrdqn or tqc, "
                                        f"got risk {risk!r}")
            risk_measure(risk)
            if self.uses_risk:
                overrides = {**overrides, "risk": risk}
        if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
            raise InvalidInputError(f"seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self.env_params = dict(env_params or {})
        if env is not None:
            self.env, self.env_id = resolve_env(env, self.env_params)
            observation_space, action_space = self.env.observation_space, self.env.action_space
        else:
            self.env, self.env_id = None, None
            if observation_space is None or action_space is None:
                raise InvalidInputError("an agent without an env needs observation_space and action_space")
        self.observation_space, self.action_space = observation_space, action_space
        self._check_spaces(observation_space, action_space)
        self.obs_shape = tuple(observation_space.shape)
        default_name = self.default_config_name(self.env_id)
        self.config_name, base_config = resolve_named_config(config, self.named_configs, self.config_class, default_name)
        self.config = replace_config(base_config, overrides) if overrides else base_config
        self.alpha = resolve_risk_param(self.risk, alpha, risk_param)
        self.num_timesteps = 0
        self.metrics: list[dict[str, Any]] = []
        self._dummy_key = jax.random.PRNGKey(0)
        self._build()
        self.state = self._init_state(jax.random.PRNGKey(self.seed))

    @property
    def risk(self) -> str:
        """The risk measure's name (``mean_std`` for ξ_α = mean − α·std, and for agents without one)."""
        return getattr(self.config, "risk", DEFAULT_RISK)

    @property
    def risk_param(self) -> float:
        """The measure's parameter: α for mean − α·std, β for CVaR, η for the others."""
        return self.alpha

    # -- hooks -----------------------------------------------------------------------------------

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        raise NotImplementedError

    def _check_spaces(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        raise NotImplementedError

    def _build(self) -> None:
        """Create the jitted functions (called once, before ``_init_state``)."""
        raise NotImplementedError

    def _init_state(self, key: jax.Array) -> Any:
        raise NotImplementedError

    def _policy_action(self, obs: np.ndarray) -> np.ndarray:
        """Evaluation-policy actions for a batch of observations (deterministic)."""
        raise NotImplementedError

    # -- prediction ------------------------------------------------------------------------------

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The evaluation policy's action for one observation or a batch, SB3's signature.

        Returns ``(action, None)`` like Stable-Baselines3. Only deterministic prediction is offered:
        the evaluation policy of these agents is greedy (on ξ_α where the penalty applies at test
        time) or the actor's mean action.
        """
        obs = np.asarray(observation, np.float32)
        single = obs.shape == self.obs_shape
        if not single and obs.shape[1:] != self.obs_shape:
            raise InvalidInputError(f"observation shape {obs.shape} does not match {self.obs_shape} or (N, *{self.obs_shape})")
        batch = obs[None] if single else obs
        actions = self._policy_action(batch)
        return (actions[0] if single else actions), None

    def __call__(self, observation: Any) -> np.ndarray:
        return self.predict(observation, deterministic=True)[0]

    # -- persistence -----------------------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        return {
            "format_version": runs.FORMAT_VERSION,
            "algo": self.algo,
            "env_id": self.env_id,
            "env_params": self.env_params,
            "alpha": self.alpha,
            "penalize": self.penalize,
            "seed": self.seed,
            "config_name": self.config_name,
            "config": config_to_dict(self.config),
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "num_timesteps": self.num_timesteps,
            "versions": runs.library_versions(),
        }

    def save(self, path: str | Path) -> Path:
        """Write ``config.json``, ``model.safetensors`` and ``metrics.csv`` into the folder ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        runs.save_pytree(path / runs.MODEL_FILE, self.state, {"algo": self.algo})
        runs.atomic_write_csv(path / runs.METRICS_FILE, self.metrics, METRIC_FIELDS)
        runs.atomic_write_json(path / runs.CONFIG_FILE, self.describe())
        return path

    @classmethod
    def load(cls, path: str | Path, env: str | gym.Env | None = None) -> Agent:
        """Rebuild an agent from a run folder, or from a shipped model named ``pretrained:NAME``
        (see :mod:`robustdrl.pretrained`). Without ``env`` the agent can predict but not learn."""
        from robustdrl.pretrained import PREFIX, load_pretrained

        if str(path).startswith(PREFIX):
            return load_pretrained(str(path), env=env)
        info = runs.read_run_config(path)
        agent = cls.from_description(info, env=env, source=str(path))
        agent.state = runs.load_pytree(Path(path) / runs.MODEL_FILE, agent.state)
        return agent

    @classmethod
    def from_description(cls, info: dict[str, Any], env: str | gym.Env | None = None,
                         source: str = "config.json") -> Agent:
        """A freshly initialised agent built from a :meth:`describe` dict (weights not loaded)."""
        path = source
        algo = info["algo"]
        agent_cls = cls if getattr(cls, "algo", None) == algo else agent_class(algo)
        config_fields = info["config"]
        if not isinstance(config_fields, dict):
            raise RunFolderError(f"{path}/config.json: 'config' must be an object")
        try:
            config = agent_cls.config_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in config_fields.items()})
        except TypeError as exc:
            raise RunFolderError(f"{path}/config.json: config does not match {agent_cls.config_class.__name__} ({exc})") from None
        agent = agent_cls(
            env,
            alpha=info.get("alpha", 0.0),
            penalize=info.get("penalize", "both"),
            seed=int(info.get("seed", 0)),
            config=config,
            observation_space=space_from_json(info["observation_space"]),
            action_space=space_from_json(info["action_space"]),
        )
        if env is None:
            agent.env_id = info.get("env_id")
        agent.env_params = dict(info.get("env_params") or {})
        agent.config_name = info.get("config_name", "custom")
        agent.num_timesteps = int(info.get("num_timesteps", 0))
        return agent

    def policy_state(self) -> dict[str, Any]:
        """The part of the state the evaluation policy reads (``policy_fields``): what a shipped
        pretrained model stores."""
        return {name: getattr(self.state, name) for name in self.policy_fields}

    def with_policy_state(self, policy: dict[str, Any]) -> None:
        """Replace the policy part of the state (the rest keeps its freshly initialised values:
        such an agent predicts like the saved one; training it further starts from fresh critics)."""
        self.state = self.state.replace(**policy)

    def _open_logging(self, total_timesteps: int, progress_bar: bool, log_dir: str | Path | None):
        """TensorBoard writer (``log_dir/tb``) and tqdm bar for a ``learn`` call; either may be None."""
        writer = bar = None
        if log_dir is not None:
            from tensorboardX import SummaryWriter

            writer = SummaryWriter(str(Path(log_dir) / "tb"))
        if progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=total_timesteps, desc=f"{self.algo} {self.env_id or ''}", unit="step", smoothing=0.1)
        return writer, bar

    # -- evaluation ------------------------------------------------------------------------------

    def evaluate(self, episodes: int = 20, seed: int = 0, env_id: str | None = None) -> dict[str, Any]:
        """Mean and std of the evaluation policy's return over ``episodes`` episodes at nominal physics."""
        from robustdrl.evaluation import evaluate_policy

        env_id = env_id or self.env_id
        if env_id is None:
            raise InvalidInputError("evaluate needs an env id: this agent was built from an unregistered env instance")
        return evaluate_policy(self, env_id, episodes=episodes, seed=seed, env_params=self.env_params)


def resolve_risk_param(risk: str, alpha: Any, risk_param: Any) -> float:
    """The parameter of measure ``risk``: ``risk_param`` if given, else ``alpha``, checked for it.

    ``alpha`` keeps its meaning (α ≥ 0 of mean − α·std) and is the leaf every measure's parameter
    lives in, so ``risk_param`` is its other name; giving both with different values is refused.
    """
    if risk_param is None:
        param = alpha
    else:
        if alpha not in (0, 0.0) and alpha != risk_param:
            raise InvalidInputError(f"give the {risk} parameter once: alpha={alpha!r} and risk_param={risk_param!r}")
        param = risk_param
    return check_alpha(param) if risk == DEFAULT_RISK else check_risk_param(risk, param)


def agent_class(algo: str) -> type[Agent]:
    from robustdrl.agents import ALGOS

    try:
        return ALGOS[algo]
    except KeyError:
        raise InvalidInputError(f"unknown algo {algo!r}; allowed: {', '.join(sorted(ALGOS))}") from None


# ----------------------------------------------------------------------------------------------
# Off-policy host loop
# ----------------------------------------------------------------------------------------------


class OffPolicyAgent(Agent):
    """Agents trained from a replay buffer on a Gymnasium env (QR-DQN, TQC, SAC).

    The loop collects ``train_freq`` env steps on the host, pushes them to the device buffer in one
    call, then runs one jitted training phase of ``gradient_steps`` updates: two device calls per
    phase plus one small policy call per env step, never a round trip per update.
    """

    def _action_spec(self) -> tuple[tuple[int, ...], Any]:
        raise NotImplementedError

    def _behaviour_action(self, obs: np.ndarray, key: jax.Array, step: int, total_timesteps: int) -> np.ndarray:
        """Behaviour-policy actions; the step's randomness is ``fold_in(key, step)``."""
        raise NotImplementedError

    def _random_action(self, rng: np.random.Generator, n_envs: int) -> np.ndarray:
        raise NotImplementedError

    def _exploration(self, step: int, total_timesteps: int) -> float:
        return float("nan")

    def _run_train_phase(self, buffer: ReplayBuffer, start_step: int, end_step: int) -> dict[str, Any]:
        raise NotImplementedError

    def _uses_epsilon_greedy(self) -> bool:
        return False

    def _greedy_behaviour_action(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def learn(self, total_timesteps: int, progress_bar: bool = False, log_dir: str | Path | None = None,
              checkpoint_every: int | None = None, callback: Callable[[Agent], Any] | None = None,
              callback_every: int | None = None) -> Agent:
        """Train for ``total_timesteps`` env steps on the agent's env.

        Args:
          total_timesteps: env steps to collect (> 0).
          progress_bar: show a progress bar (tqdm).
          log_dir: if given, write TensorBoard events to ``log_dir/tb`` and save a checkpoint of the
            run folder there every ``checkpoint_every`` steps.
          callback: called as ``callback(agent)`` every ``callback_every`` env steps (after that
            step's training phase), e.g. to evaluate a learning curve inside one ``learn`` call, so
            that schedules and the replay buffer are those of one uninterrupted run.
        """
        if not isinstance(total_timesteps, int | np.integer) or isinstance(total_timesteps, bool) or total_timesteps <= 0:
            raise InvalidInputError(f"total_timesteps must be an integer > 0, got {total_timesteps!r}")
        if callback is not None and (not isinstance(callback_every, int) or callback_every <= 0):
            raise InvalidInputError(f"callback_every must be an integer > 0 when a callback is given, got {callback_every!r}")
        if self.env is None:
            raise InvalidInputError("this agent has no env (loaded without one); pass env= to load() to train")
        config = self.config
        env = self.env
        writer, bar = self._open_logging(total_timesteps, progress_bar, log_dir)

        action_shape, action_dtype = self._action_spec()
        # The buffer holds min(buffer_size, all steps this agent will have seen); a later learn()
        # call that needs more room grows it, keeping the transitions already stored.
        needed = min(config.buffer_size, max(total_timesteps + self.num_timesteps, 1))
        if not hasattr(self, "_buffer") or self._buffer.capacity < needed:
            grown = replay_init(needed, self.obs_shape, action_shape, action_dtype)
            if hasattr(self, "_buffer"):
                # A buffer smaller than buffer_size has never wrapped: its first `size` rows are in order.
                size = int(self._buffer.size)
                grown = replay_add(grown, jax.tree.map(lambda x: x[:size], self._buffer.data))
            self._buffer = grown
            self._add = jax.jit(replay_add, donate_argnums=0)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.num_timesteps]))
        act_key = jax.random.fold_in(jax.random.PRNGKey(self.seed), self.num_timesteps + 1)

        obs, _ = env.reset(seed=self.seed if self.num_timesteps == 0 else int(rng.integers(2**31)))
        episode_return, episode_length, episode = 0.0, 0, len(self.metrics)
        pending: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated")}
        last_metrics: dict[str, float] = {}
        start_step = self.num_timesteps
        end = self.num_timesteps + total_timesteps
        self._learn_span = (start_step, total_timesteps)  # for learning-rate schedules
        phase_start = self.num_timesteps
        next_checkpoint = start_step + checkpoint_every if checkpoint_every else None
        started = time.perf_counter()
        while self.num_timesteps < end:
            step = self.num_timesteps
            if step < config.learning_starts:
                action = self._random_action(rng, 1)[0]
            elif self._uses_epsilon_greedy():
                # ε-greedy decided on the host: a random action costs no network call.
                if rng.random() < self._exploration(step - start_step, total_timesteps):
                    action = self._random_action(rng, 1)[0]
                else:
                    action = self._greedy_behaviour_action(obs[None])[0]
            else:
                # The agent derives the step's key from (act_key, step) inside its jitted policy call.
                action = self._behaviour_action(obs[None], act_key, step, total_timesteps)[0]
            next_obs, reward, terminated, truncated, _ = env.step(self._env_action(action))
            pending["obs"].append(obs)
            pending["action"].append(action)
            pending["reward"].append(reward)
            pending["next_obs"].append(next_obs)
            pending["terminated"].append(terminated)
            pending["truncated"].append(truncated)
            episode_return += float(reward)
            episode_length += 1
            self.num_timesteps += 1
            if terminated or truncated:
                episode += 1
                row = {
                    "step": self.num_timesteps, "episode": episode, "episode_return": episode_return,
                    "episode_length": episode_length, "loss": last_metrics.get("loss", float("nan")),
                    "exploration": self._exploration(step - start_step, total_timesteps),
                    "time": round(time.perf_counter() - started, 3),
                }
                self.metrics.append(row)
                if writer is not None:
                    writer.add_scalar("rollout/episode_return", episode_return, self.num_timesteps)
                    writer.add_scalar("rollout/episode_length", episode_length, self.num_timesteps)
                obs, _ = env.reset()
                episode_return, episode_length = 0.0, 0
            else:
                obs = next_obs
            if (self.num_timesteps - start_step) % config.train_freq == 0 or self.num_timesteps == end:
                self._buffer = self._add(self._buffer, transitions_from_numpy(**pending))
                for v in pending.values():
                    v.clear()
                if self.num_timesteps > config.learning_starts and (self.num_timesteps - start_step) % config.train_freq == 0:
                    metrics = self._run_train_phase(self._buffer, phase_start, self.num_timesteps)
                    last_metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
                    if writer is not None:
                        for k, v in last_metrics.items():
                            writer.add_scalar(f"train/{k}", v, self.num_timesteps)
                    phase_start = self.num_timesteps
                if bar is not None:
                    bar.update(self.num_timesteps - bar.n)
                    if self.metrics:
                        bar.set_postfix(ret=f"{self.metrics[-1]['episode_return']:.1f}", refresh=False)
                if log_dir is not None and next_checkpoint is not None and self.num_timesteps >= next_checkpoint:
                    self.save(log_dir)
                    next_checkpoint += checkpoint_every
            if callback is not None and (self.num_timesteps - start_step) % callback_every == 0:
                callback(self)
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        jax.block_until_ready(self.state)
        return self

    def _env_action(self, action: np.ndarray) -> Any:
        return action


__all__ = ["Agent", "OffPolicyAgent", "agent_class", "resolve_env", "space_from_json", "space_to_json"]
