"""Pretrained agents shipped inside the package: the paper's CartPole and Acrobot agents and the
MuJoCo agents (Hopper, Walker2d, HalfCheetah) of the ``cpu`` tier.

A shipped model is named ``pretrained:EXPERIMENT/MODEL`` — e.g. ``pretrained:cartpole/qrdqn-a1-s0``
(QR-DQN, α = 1, full penalisation, seed 0), ``pretrained:cartpole/qrdqn-a3-train-s2`` (the
ablation: the penalty only in training), ``pretrained:acrobot/ppo-s1`` — and is accepted wherever a
run folder is: ``robustdrl.load``, ``Agent.load``, ``evaluate_robustness``, ``robustdrl evaluate``,
``robustdrl plot`` (its robustness table from the sweep that made it).

What is stored: only the state the evaluation policy reads (``Agent.policy_fields``: QR-DQN's
online network and α, PPO's network and observation statistics, the actor of TQC, SAC, TD3,
M2TD3 and RARL), as float32 — bit for bit the
trained agent's — in one safetensors file per model whose SHA-256 is recorded in ``index.json`` and
checked on every load. The index also holds each model's full run description
(algo, env, α, penalize, seed, config, library versions) and its nominal return, measured from the
shipped file itself: ``robustdrl evaluate pretrained:NAME`` reproduces it exactly. A loaded
pretrained agent predicts; it has no replay buffer, optimiser state or critics to continue training.

Made by ``python scripts/make_pretrained.py results/STUDY [--cells GLOB]`` from the sweeps of
``robustdrl reproduce STUDY`` (``cartpole``, ``acrobot``, ``hopper --tier cpu``, ...).
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from robustdrl import runs
from robustdrl.agents.base import Agent, check_description
from robustdrl.errors import InvalidInputError, RunFolderError
from robustdrl.evaluation import with_risk_column
from robustdrl.risk import DEFAULT_RISK, check_risk_param
from robustdrl.validation import check_alpha, check_penalize, check_value

PREFIX = "pretrained:"
INDEX_FILE = "index.json"
ROBUSTNESS_FILE = "robustness.csv.gz"  # per experiment: the sweep's tidy evaluation rows of every shipped model
FORMAT_VERSION = 1


def data_dir() -> Path:
    return Path(str(resources.files("robustdrl") / "pretrained_models"))


def _read_index(folder: Path | None = None) -> dict[str, Any]:
    path = (folder or data_dir()) / INDEX_FILE
    try:
        index = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RunFolderError(f"the pretrained index {path} cannot be read ({exc.__class__.__name__})") from None
    if not isinstance(index, dict) or not isinstance(index.get("models"), dict):
        raise RunFolderError(f"the pretrained index {path} has no 'models' object")
    return index


def list_pretrained(experiment: str | None = None) -> list[str]:
    """Names of the shipped models (``EXPERIMENT/MODEL``), optionally of one experiment."""
    names = sorted(_read_index()["models"])
    if experiment is not None:
        names = [n for n in names if n.split("/", 1)[0] == experiment]
    return names


def _strip(name: str) -> str:
    return name[len(PREFIX):] if name.startswith(PREFIX) else name


def pretrained_info(name: str) -> dict[str, Any]:
    """The index entry of one model: ``file``, ``sha256``, ``run`` (its description), ``nominal``."""
    key = _strip(name)
    models = _read_index()["models"]
    if key not in models:
        experiments = sorted({n.split("/", 1)[0] for n in models})
        hint = ""
        close = [n for n in sorted(models) if n.split("/", 1)[0] == key.split("/", 1)[0]]
        if close:
            hint = f"; e.g. {', '.join(PREFIX + n for n in close[:3])} (robustdrl pretrained lists all)"
        raise RunFolderError(
            f"no pretrained model {PREFIX}{key}: shipped experiments are {', '.join(experiments)}{hint}"
        )
    return _check_entry(key, models[key])


def _check_entry(key: str, entry: Any) -> dict[str, Any]:
    """One index entry with what readers of it use checked: the file, its checksum, the run's
    description and the nominal return."""

    try:
        if not isinstance(entry, dict):
            raise InvalidInputError("must be an object")
        file = check_value("file", entry.get("file"), str)
        if not file or Path(file).is_absolute() or ".." in Path(file).parts:
            raise InvalidInputError(f"file must be a path inside the package, got {file!r}")
        check_value("sha256", entry.get("sha256"), str)
        run = check_description(entry.get("run"))
        for name in ("env_id", "alpha", "penalize", "seed", "num_timesteps"):
            if name not in run or run[name] is None:
                raise InvalidInputError(f"run lacks {name!r}")
        risk = run["config"].get("risk", DEFAULT_RISK)
        if risk == DEFAULT_RISK:
            check_alpha(run["alpha"])
        else:  # the parameter of the run's measure (β, η) sits in alpha
            check_risk_param(risk, run["alpha"])
        check_penalize(run["penalize"])
        _check_nominal(entry.get("nominal"))
    except InvalidInputError as exc:
        raise RunFolderError(f"the pretrained index entry {key}: {exc} (reinstall robustdrl)") from None
    return entry


def _check_nominal(nominal: Any) -> None:

    if not isinstance(nominal, dict):
        raise InvalidInputError("nominal must be an object")
    check_value("nominal.mean", nominal.get("mean"), float)
    check_value("nominal.episodes", nominal.get("episodes"), int)
    ci95 = check_value("nominal.ci95", nominal.get("ci95"), tuple[float, ...])
    if len(ci95) != 2:
        raise InvalidInputError(f"nominal.ci95 must be two numbers, got {list(ci95)}")


def _storage_template(policy: Any) -> Any:
    """The stored arrays: the policy state as it is (float32). Rounding weights to float16 would
    halve the files but changed the nominal return of 18 of the 50 CartPole agents (by up to 22
    points), so the shipped agents would no longer be the ones the reports describe."""
    import jax

    return jax.tree.map(lambda leaf: np.asarray(jax.device_get(leaf)), policy)


def load_pretrained(name: str, env: Any = None):
    """A shipped model as an agent (it predicts; see the module docstring)."""
    import jax
    import jax.numpy as jnp

    entry = pretrained_info(name)
    path = data_dir() / entry["file"]
    try:
        data = path.read_bytes()
    except OSError:
        raise RunFolderError(f"{PREFIX}{_strip(name)}: its weights file {path} is missing from the install") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry["sha256"]:
        raise RunFolderError(
            f"{PREFIX}{_strip(name)}: {path.name} has SHA-256 {digest[:12]}…, the index records "
            f"{entry['sha256'][:12]}… (the file is corrupted; reinstall robustdrl)"
        )
    agent = Agent.from_description(entry["run"], env=env, source=f"{PREFIX}{_strip(name)} (its index entry)")
    template = agent.policy_state()
    stored = runs.load_pytree(path, _storage_template(template))
    agent.with_policy_state(jax.tree.map(lambda s, t: jnp.asarray(s, dtype=t.dtype), stored, template))
    return agent


def export_policy(agent, path: Path) -> str:
    """Write an agent's policy state in the shipped format; return the file's SHA-256."""
    import jax
    from safetensors.numpy import save

    flat = runs.flatten_pytree(_storage_template(jax.device_get(agent.policy_state())))
    metadata = {"algo": agent.algo, "format": "robustdrl-pretrained-1"}
    if not _same_contents(path, flat, metadata):
        # safetensors writes its metadata in hash-map order, so re-exporting the same policy gives
        # other bytes (and another checksum): an unchanged file is kept as it is.
        runs.atomic_write_bytes(path, save(flat, metadata=metadata))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _same_contents(path: Path, flat: dict, metadata: dict) -> bool:
    """Whether the safetensors file at ``path`` holds exactly ``flat`` (names, dtypes, values) and ``metadata``."""
    from safetensors import SafetensorError, safe_open

    if not path.is_file():
        return False
    try:
        with safe_open(str(path), "np") as handle:
            if handle.metadata() != metadata or sorted(handle.keys()) != sorted(flat):
                return False
            stored = {k: handle.get_tensor(k) for k in flat}
            return all(stored[k].dtype == flat[k].dtype and np.array_equal(stored[k], flat[k]) for k in flat)
    except (SafetensorError, OSError):  # unreadable: rewrite it
        return False


def robustness_table(name: str):
    """The sweep's tidy evaluation rows (RESULT_COLUMNS) of one shipped model, for ``plot``."""
    import pandas as pd

    key = _strip(name)
    pretrained_info(key)  # a clear error for an unknown name
    path = data_dir() / key.split("/", 1)[0] / ROBUSTNESS_FILE
    try:
        with gzip.open(path, "rb") as handle:
            table = pd.read_csv(io.BytesIO(handle.read()))
    except (OSError, ValueError, EOFError) as exc:
        raise RunFolderError(f"{PREFIX}{key}: its robustness table {path} cannot be read ({exc.__class__.__name__})") from None
    rows = table[table["model"] == key.split("/", 1)[1]].drop(columns=["model"])
    if rows.empty:
        raise RunFolderError(f"{PREFIX}{key}: no robustness rows in {path}")

    return with_risk_column(rows.reset_index(drop=True))



__all__ = ["PREFIX", "export_policy", "list_pretrained", "load_pretrained", "pretrained_info", "robustness_table"]
