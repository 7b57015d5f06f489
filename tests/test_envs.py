"""Perturbable dynamics: parameters change the physics as the equations say, and come back exactly."""

from __future__ import annotations

import ast
import math
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from robustdrl.cli import run
from robustdrl.envs import PerturbableEnv, make_env, param_specs
from robustdrl.envs import params as params_module
from robustdrl.errors import InvalidInputError, MujocoWarning

TAU = 0.02  # CartPole's Euler step (s)


@pytest.fixture(autouse=True)
def _mujoco_log_in_tmp(tmp_path, monkeypatch):
    """MuJoCo writes compiler warnings (HalfCheetah's deprecated settotalmass) to MUJOCO_LOG.TXT in
    the working directory; keep it out of the repository."""
    monkeypatch.chdir(tmp_path)


def cartpole_accelerations(state, force, pole_length, pole_mass=0.1, cart_mass=1.0, gravity=9.8):
    """Angular and cart acceleration of the cart-pole (Florian 2005, frictionless), written from the
    equations rather than from Gymnasium's code; ``l`` is the distance to the pole's centre of mass."""
    _, _, theta, theta_dot = state
    half = pole_length / 2.0
    total = pole_mass + cart_mass
    theta_acc = (gravity * math.sin(theta) + math.cos(theta) * (-force - pole_mass * half * theta_dot**2 * math.sin(theta)) / total) / (
        half * (4.0 / 3.0 - pole_mass * math.cos(theta) ** 2 / total)
    )
    x_acc = (force + pole_mass * half * (theta_dot**2 * math.sin(theta) - theta_acc * math.cos(theta))) / total
    return theta_acc, x_acc


# ----------------------------------------------------------------------------------------------
# CartPole
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("pole_length", [1.0, 2.5])
def test_cartpole_step_follows_the_cart_pole_equations(pole_length):
    env = make_env("CartPole-v1", pole_length=pole_length)
    env.reset(seed=0)
    state = np.array([0.1, -0.2, 0.08, 0.5])
    env.unwrapped.state = state.copy()
    obs, *_ = env.step(1)  # push right with force_mag = 10 N
    theta_acc, x_acc = cartpole_accelerations(state, 10.0, pole_length)
    np.testing.assert_allclose(env.unwrapped.state[3], state[3] + TAU * theta_acc, rtol=1e-12)
    np.testing.assert_allclose(env.unwrapped.state[1], state[1] + TAU * x_acc, rtol=1e-12)
    np.testing.assert_allclose(obs[3], state[3] + TAU * theta_acc, rtol=1e-6)


def test_longer_pole_falls_slower():
    state = np.array([0.0, 0.0, 0.1, 0.0])
    accelerations = []
    for pole_length in (1.0, 2.0):
        env = make_env("CartPole-v1", pole_length=pole_length)
        env.reset(seed=0)
        env.unwrapped.state = state.copy()
        env.step(1)
        accelerations.append((env.unwrapped.state[3] - state[3]) / TAU)
    assert abs(accelerations[1]) < abs(accelerations[0])  # angular acceleration scales as 1 / length


def test_cartpole_derived_quantities_are_recomputed():
    env = make_env("CartPole-v1", pole_length=3.0, pole_mass=0.2, cart_mass=2.0, gravity=5.0, force_mag=7.0)
    u = env.unwrapped
    assert u.length == 1.5  # Gymnasium's length is half the pole
    assert u.masspole == 0.2 and u.masscart == 2.0
    assert u.total_mass == pytest.approx(2.2)
    assert u.polemass_length == pytest.approx(0.3)
    assert u.gravity == 5.0 and u.force_mag == 7.0
    assert env.get_params() == {"pole_length": 3.0, "pole_mass": 0.2, "cart_mass": 2.0, "gravity": 5.0, "force_mag": 7.0}


def test_cartpole_nominal_restored_exactly():
    fresh = gym.make("CartPole-v1").unwrapped
    names = ["length", "masspole", "masscart", "total_mass", "polemass_length", "gravity", "force_mag"]
    env = make_env("CartPole-v1", pole_length=1.7, pole_mass=0.3)
    env.reset_params()
    assert [getattr(env.unwrapped, n) for n in names] == [getattr(fresh, n) for n in names]
    env.set_params(pole_length=2.0)
    env.set_params(pole_length=1.0)
    assert env.unwrapped.polemass_length == fresh.polemass_length


def test_set_params_keeps_unnamed_values_and_reset_option_sets_params():
    env = make_env("CartPole-v1", pole_mass=0.2)
    env.set_params(pole_length=1.5)
    assert env.get_params()["pole_mass"] == 0.2
    obs, _ = env.reset(seed=3, options={"params": {"pole_length": 0.5}})
    assert env.get_params()["pole_length"] == 0.5 and env.unwrapped.length == 0.25
    # The initial-state distribution does not depend on the physics: same seed, same first observation.
    reference, _ = gym.make("CartPole-v1").reset(seed=3)
    np.testing.assert_array_equal(obs, reference)
    with pytest.raises(InvalidInputError, match="mapping"):
        env.reset(options={"params": [1.0]})


def test_parameters_are_per_instance():
    perturbed = make_env("Acrobot-v1", link_length_1=1.5, link_mass_2=2.0)
    other = make_env("Acrobot-v1")
    assert perturbed.unwrapped.LINK_LENGTH_1 == 1.5 and perturbed.unwrapped.LINK_MASS_2 == 2.0
    assert other.unwrapped.LINK_LENGTH_1 == 1.0 and other.unwrapped.LINK_MASS_2 == 1.0


def test_acrobot_link_masses_change_the_dynamics():
    state = np.array([0.3, -0.2, 0.1, 0.4, 1.0])  # theta1, theta2, dtheta1, dtheta2, torque
    nominal = make_env("Acrobot-v1").unwrapped._dsdt(state)
    heavy = make_env("Acrobot-v1", link_mass_2=2.0).unwrapped._dsdt(state)
    assert not np.allclose(nominal[2:4], heavy[2:4])


def test_acrobot_refuses_link_length_2_with_the_reason():
    with pytest.raises(InvalidInputError, match="no effect on Acrobot's dynamics") as info:
        make_env("Acrobot-v1", link_length_2=1.5)
    assert "link_length_1" in str(info.value)


def test_pendulum_step_follows_its_equation():
    mass, length, gravity = 2.0, 0.5, 9.0
    env = make_env("Pendulum-v1", mass=mass, pendulum_length=length, gravity=gravity)
    env.reset(seed=0)
    theta, theta_dot, torque, dt = 0.4, -0.3, 1.5, 0.05
    env.unwrapped.state = np.array([theta, theta_dot])
    env.step(np.array([torque], np.float32))
    expected = theta_dot + (3 * gravity / (2 * length) * math.sin(theta) + 3.0 / (mass * length**2) * torque) * dt
    assert env.unwrapped.state[1] == pytest.approx(expected, rel=1e-6)


# ----------------------------------------------------------------------------------------------
# MuJoCo
# ----------------------------------------------------------------------------------------------

DERIVED_FIELDS = ["body_mass", "body_inertia", "body_subtreemass", "body_invweight0", "dof_invweight0",
                  "actuator_acc0", "geom_friction"]


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"])
def test_mujoco_mass_scale_doubles_total_mass_and_nominal_is_restored(env_id):
    env = make_env(env_id)
    model = env.unwrapped.model
    nominal = {name: getattr(model, name).copy() for name in DERIVED_FIELDS}
    env.set_params(mass_scale=2.0)
    assert model.body_mass.sum() == pytest.approx(2.0 * nominal["body_mass"].sum(), rel=1e-12)
    assert model.body_subtreemass[0] == pytest.approx(2.0 * nominal["body_subtreemass"][0], rel=1e-12)
    assert mujoco.mj_getTotalmass(model) == pytest.approx(2.0 * nominal["body_mass"].sum(), rel=1e-12)
    env.set_params(mass_scale=1.0)
    for name in DERIVED_FIELDS:
        np.testing.assert_array_equal(getattr(model, name), nominal[name], err_msg=name)


def test_mujoco_body_and_friction_scales():
    env = make_env("Hopper-v5", torso_mass_scale=3.0, mass_scale=0.5, friction_scale=0.25)
    model = env.unwrapped.model
    fresh = gym.make("Hopper-v5").unwrapped.model
    torso = model.body("torso").id
    thigh = model.body("thigh").id
    assert model.body_mass[torso] == pytest.approx(1.5 * fresh.body_mass[torso])
    assert model.body_mass[thigh] == pytest.approx(0.5 * fresh.body_mass[thigh])
    np.testing.assert_allclose(model.geom_friction, 0.25 * fresh.geom_friction)
    env.reset_params()
    np.testing.assert_array_equal(model.body_mass, fresh.body_mass)
    np.testing.assert_array_equal(model.geom_friction, fresh.geom_friction)


def test_mujoco_mass_changes_the_simulated_motion():
    finals = []
    for mass_scale in (1.0, 2.0):
        env = make_env("Hopper-v5", mass_scale=mass_scale)
        env.reset(seed=0)
        for _ in range(20):
            obs, *_ = env.step(np.full(3, 0.5, np.float32))
        finals.append(obs)
    assert not np.allclose(finals[0], finals[1])


def test_mujoco_compiler_warnings_become_one_python_warning_class_not_stderr_lines(capfd):
    previous = mujoco.get_mju_user_warning()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for mass_scale in (0.5, 1.0, 2.0):
            make_env("HalfCheetah-v5", mass_scale=mass_scale).close()
        make_env("CartPole-v1").close()
    assert "WARNING" not in capfd.readouterr().err
    from_mujoco = [w for w in caught if str(w.message).startswith("MuJoCo: ")]
    assert all(w.category is MujocoWarning for w in from_mujoco)
    assert len(from_mujoco) % 3 == 0  # each build's own warnings, none lost or repeated
    assert mujoco.get_mju_user_warning() is previous


def test_a_mujoco_warning_turned_into_an_error_raises_instead_of_aborting():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_env("HalfCheetah-v5").close()
    if not caught:
        pytest.skip("this MuJoCo compiles HalfCheetah's XML without a warning")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MujocoWarning)
        with pytest.raises(MujocoWarning, match="^MuJoCo: "):
            make_env("HalfCheetah-v5")
    make_env("HalfCheetah-v5").close()  # the process and MuJoCo's handler are intact


def test_mujoco_param_names():
    names = [spec.name for spec in param_specs("Hopper-v5")]
    assert names == ["mass_scale", "friction_scale", "floor_friction_scale", "torso_mass_scale", "thigh_mass_scale", "leg_mass_scale", "foot_mass_scale"]
    assert all(spec.default == 1.0 for spec in param_specs("Walker2d-v5"))
    assert "bthigh_mass_scale" in [spec.name for spec in param_specs("HalfCheetah-v5")]


# ----------------------------------------------------------------------------------------------
# The parameter-space definitions
# ----------------------------------------------------------------------------------------------


def test_cartpole_specs_follow_the_design():
    specs = {spec.name: spec for spec in param_specs("CartPole-v1")}
    assert {n: s.default for n, s in specs.items()} == {
        "pole_length": 1.0, "pole_mass": 0.1, "cart_mass": 1.0, "gravity": 9.8, "force_mag": 10.0}
    assert specs["pole_length"].unit == "m" and specs["pole_length"].low > 0
    assert all(s.low <= s.default <= s.high for s in specs.values())
    assert [s.name for s in param_specs("Acrobot-v1")] == ["link_length_1", "link_mass_1", "link_mass_2"]
    assert {s.name: s.default for s in param_specs("Pendulum-v1")} == {"mass": 1.0, "pendulum_length": 1.0, "gravity": 10.0}


def test_defaults_are_gymnasiums_nominal_physics():
    """The pure-data defaults must be what Gymnasium builds, or "nominal" would be a perturbation."""
    cartpole = gym.make("CartPole-v1").unwrapped
    for attribute, value in params_module.CARTPOLE.physics(params_module.CARTPOLE.defaults()).items():
        assert getattr(cartpole, attribute) == value, attribute
    acrobot = gym.make("Acrobot-v1").unwrapped
    for attribute, value in params_module.ACROBOT.physics(params_module.ACROBOT.defaults()).items():
        assert getattr(acrobot, attribute) == value, attribute
    pendulum = gym.make("Pendulum-v1").unwrapped
    for attribute, value in params_module.PENDULUM.physics(params_module.PENDULUM.defaults()).items():
        assert getattr(pendulum, attribute) == value, attribute


def test_params_module_is_pure_data():
    """The JAX-native envs reuse it, so it must not pull in Gymnasium or MuJoCo."""
    tree = ast.parse(Path(params_module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
    assert not imported & {"gymnasium", "mujoco", "jax", "numpy"}
    assert imported <= {"__future__", "math", "numbers", "collections", "dataclasses", "typing", "collections.abc", "robustdrl.errors"}


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "params", "match"), [
    ("CartPole-v1", {"pole_lenght": 1.0}, r"unknown parameter 'pole_lenght'.*valid: pole_length \[0.05, 10\] m, pole_mass"),
    ("CartPole-v1", {"length": 1.0}, "half the pole; use pole_length"),
    ("CartPole-v1", {"pole_length": 50.0}, r"pole_length=50 .*outside its valid range \[0.05, 10\] m"),
    ("CartPole-v1", {"pole_length": 0.0}, "is a length and must be > 0"),
    ("CartPole-v1", {"pole_mass": -0.1}, "is a mass and must be > 0"),
    ("CartPole-v1", {"pole_length": float("nan")}, "finite"),
    ("CartPole-v1", {"gravity": float("inf")}, "finite"),
    ("CartPole-v1", {"pole_length": "long"}, "must be a number"),
    ("CartPole-v1", {"pole_length": True}, "must be a number"),
    ("Pendulum-v1", {"pendulum_length": -1.0}, "is a length and must be > 0"),
    ("Pendulum-v1", {"length": 1.0}, "use pendulum_length"),
    ("Acrobot-v1", {"link_mass_1": 0.0}, "is a mass and must be > 0"),
    ("Hopper-v5", {"mass_scale": 0.0}, "must be > 0"),
    ("Hopper-v5", {"head_mass_scale": 2.0}, "valid: mass_scale .*torso_mass_scale"),
    ("Hopper-v5", {"friction_scale": 1000.0}, "outside its valid range"),
    ("MountainCar-v0", {"gravity": 1.0}, "has no perturbable parameters"),
    ("NoSuchEnv-v0", {}, "unknown env id"),
])
def test_bad_params_raise_one_line_value_errors(env_id, params, match):
    with pytest.raises(InvalidInputError, match=match) as info:
        make_env(env_id, **params)
    assert isinstance(info.value, ValueError)
    assert "\n" not in str(info.value)


def test_a_rejected_call_changes_nothing():
    env = make_env("CartPole-v1")
    with pytest.raises(InvalidInputError):
        env.set_params(pole_length=2.0, pole_mass=-1.0)
    assert env.get_params()["pole_length"] == 1.0 and env.unwrapped.length == 0.5


def test_unperturbable_env_still_works():
    env = make_env("MountainCar-v0")
    assert isinstance(env, PerturbableEnv) and env.get_params() == {}
    env.reset(seed=0)
    env.step(1)
    with pytest.raises(InvalidInputError, match="no perturbable parameters"):
        param_specs("MountainCar-v0")


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def test_cli_params_lists_names_defaults_and_ranges(capsys):
    assert run(["params", "CartPole-v1"]) == 0
    out = capsys.readouterr().out
    assert "pole_length" in out and "[0.05, 10]" in out and "9.8" in out
    assert run(["params", "Hopper-v5"]) == 0
    assert "torso_mass_scale" in capsys.readouterr().out


@pytest.mark.parametrize("env_id", ["MountainCar-v0", "NoSuchEnv-v0"])
def test_cli_params_bad_env_is_a_one_line_error(capsys, env_id):
    assert run(["params", env_id]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1
    assert "Traceback" not in captured.err and captured.out == ""


def test_no_parameter_takes_a_results_column_name():
    # A set's parameters become columns of the results table beside its own (episode length is
    # "length"): a parameter of the same name would silently overwrite one of them.
    from robustdrl.envs.params import CLASSIC_FAMILIES, MUJOCO_GLOBAL_SPECS, UNCERTAINTY_SETS
    from robustdrl.tables import RESERVED_COLUMNS, result_table

    names = {s.name for family in CLASSIC_FAMILIES.values() for s in family.specs}
    names |= {s.name for s in MUJOCO_GLOBAL_SPECS}
    names |= {name for chosen in UNCERTAINTY_SETS.values() for name in chosen.names}
    assert "pendulum_length" in names and not names & RESERVED_COLUMNS
    table = result_table("Pendulum-v1", {"seed": 0}, {"mass": [1.0, 2.0], "pendulum_length": [0.5, 1.0]},
                         np.full((4, 2), -100.0), np.full((4, 2), 200))
    assert table["pendulum_length"].tolist() == [0.5, 0.5, 1.0, 1.0, 0.5, 0.5, 1.0, 1.0]
    assert (table["length"] == 200).all()
    with pytest.raises(ValueError, match="length would overwrite"):
        result_table("Pendulum-v1", {"seed": 0}, {"mass": [1.0, 2.0], "length": [0.5, 1.0]},
                     np.zeros((4, 2)), np.zeros((4, 2)))
