"""Configuration: typed loading of mechanism.yaml / console.yaml, parameter sets, bad input.

Every malformed file is written to tmp_path; every error must name the bad input.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from arash_dynamics import (
    ConfigError,
    ConsoleConfig,
    ConsoleModel,
    MechanismConfig,
    ParameterSetError,
    config_dir,
    save_parameter_set,
)
from arash_dynamics.config import BODY_NAMES
from arash_dynamics.urdf import generate_urdf
from oracles.spec_dynamics import SpecDynamics
from support import REPO

CONFIG = REPO / "config"


@pytest.fixture(scope="module")
def mechanism() -> MechanismConfig:
    return MechanismConfig.load()


@pytest.fixture(scope="module")
def raw_mechanism() -> dict:
    return yaml.safe_load((CONFIG / "mechanism.yaml").read_text(encoding="utf-8"))


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def cad_entry(raw_mechanism: dict) -> dict:
    """A deep copy of the cad entry with a name: the layout of a saved parameter file."""
    return {"name": "candidate", **copy.deepcopy(raw_mechanism["parameter_sets"]["cad"])}


# ---------------------------------------------------------------------------- the files as shipped
def test_shipped_config_loads_with_the_spec_values(mechanism):
    geo = mechanism.geometry
    assert geo.l1234 == pytest.approx(0.347, abs=1e-12)
    assert np.degrees(geo.theta) == pytest.approx(42.0, abs=1e-9)
    assert np.degrees(geo.alpha) == pytest.approx(50.0, abs=1e-9)
    assert mechanism.gravity == 9.80665
    np.testing.assert_allclose(
        np.degrees(mechanism.workspace_lower[:2]), [-45.0, -30.0], atol=1e-9
    )
    np.testing.assert_allclose(np.degrees(mechanism.workspace_upper[:2]), [45.0, 60.0], atol=1e-9)
    np.testing.assert_allclose(mechanism.workspace_lower[2], -0.027)
    np.testing.assert_allclose(mechanism.workspace_upper[2], 0.016)
    cad = mechanism.parameter_set("cad")
    identified = mechanism.parameter_set("identified")
    assert [b.name for b in cad.bodies] == list(BODY_NAMES)
    assert cad.psi0 == -0.34906585 and identified.psi0 == -0.44673
    np.testing.assert_array_equal(
        identified.masses(),
        [0.78122, 0.52964, 0.050925, 0.032443, 0.018415, 0.012418, 0.26115, 0.039638],
    )
    # identified inherits centres of mass and inertias from cad
    for a, b in zip(cad.bodies, identified.bodies):
        np.testing.assert_array_equal(a.com, b.com)
        np.testing.assert_array_equal(a.inertia_tensor(), b.inertia_tensor())


def test_inertia_tensor_negates_the_listed_products(mechanism):
    body = mechanism.parameter_set("cad").bodies[1]  # yoke: every product non-zero
    tensor = body.inertia_tensor()
    assert tensor[0, 1] == -body.ixy and tensor[0, 2] == -body.ixz and tensor[1, 2] == -body.iyz
    np.testing.assert_array_equal(tensor, tensor.T)
    assert np.diag(tensor).tolist() == [body.ixx, body.iyy, body.izz]


def test_committed_urdf_is_the_generated_one(mechanism):
    """config/arash.urdf must be exactly generate_urdf(cad): the two can never drift."""
    committed = (CONFIG / "arash.urdf").read_text(encoding="utf-8")
    assert committed == generate_urdf(mechanism, mechanism.parameter_set("cad")), (
        "config/arash.urdf is stale: run python -m arash_dynamics.urdf --output config/arash.urdf"
    )


# ---------------------------------------------------------------------------- config_dir search
def test_config_dir_defaults_to_the_source_tree(monkeypatch):
    monkeypatch.delenv("ARASH_CONFIG_DIR", raising=False)
    assert config_dir() == CONFIG


def test_config_dir_honours_the_environment(monkeypatch, tmp_path):
    (tmp_path / "mechanism.yaml").write_text(
        (CONFIG / "mechanism.yaml").read_text(encoding="utf-8")
    )
    monkeypatch.setenv("ARASH_CONFIG_DIR", str(tmp_path))
    assert config_dir() == tmp_path
    assert MechanismConfig.load().source == str(tmp_path / "mechanism.yaml")


def test_config_dir_without_mechanism_yaml_is_an_error(monkeypatch, tmp_path):
    monkeypatch.setenv("ARASH_CONFIG_DIR", str(tmp_path))
    with pytest.raises(ConfigError, match="ARASH_CONFIG_DIR.*no mechanism.yaml"):
        config_dir()


# ---------------------------------------------------------------------------- unknown set
@pytest.mark.parametrize("loader", ["mechanism", "model"])
def test_unknown_parameter_set_names_the_input_and_the_choices(mechanism, loader):
    with pytest.raises(ParameterSetError) as info:
        if loader == "mechanism":
            mechanism.parameter_set("cda")
        else:
            ConsoleModel.load(params="cda")
    assert (
        "'cda'" in str(info.value) and "cad" in str(info.value) and "identified" in str(info.value)
    )


def test_missing_parameter_file_names_the_path(mechanism, tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ParameterSetError, match="nope.yaml.*does not exist"):
        mechanism.parameter_set(missing)


# ---------------------------------------------------------------------------- malformed parameter files
def _drop_mass(entry):
    del entry["bodies"][3]["mass"]


def _swap_bodies(entry):
    entry["bodies"][4], entry["bodies"][5] = entry["bodies"][5], entry["bodies"][4]


def _non_pd_inertia(entry):
    entry["bodies"][2]["inertia"]["ixz"] = 1.0e-3  # |Ixz| far above sqrt(Ixx Izz): indefinite


def _negative_moment(entry):
    entry["bodies"][6]["inertia"]["iyy"] = -1.0e-4


def _text_mass(entry):
    entry["bodies"][0]["mass"] = "heavy"


def _nan_com(entry):
    entry["bodies"][7]["com"] = [0.0, float("nan"), 0.0]


def _short_com(entry):
    entry["bodies"][1]["com"] = [0.0, 0.0]


def _seven_bodies(entry):
    entry["bodies"].pop()


def _no_psi0(entry):
    del entry["psi0"]


def _text_psi0(entry):
    entry["psi0"] = "twenty degrees"


def _zero_mass(entry):
    entry["bodies"][5]["mass"] = 0.0


def _inherits_unknown(entry):
    entry.clear()
    entry.update({"name": "x", "inherits": "cadd", "masses": [1.0] * 8})


def _inherits_bad_masses(entry):
    entry.clear()
    entry.update({"name": "x", "inherits": "cad", "masses": [1.0] * 7})


def _inherits_negative_mass(entry):
    entry.clear()
    entry.update({"name": "x", "inherits": "cad", "masses": [1.0] * 7 + [-0.1]})


def _bool_inertia(entry):
    entry["bodies"][0]["inertia"]["ixx"] = True


MALFORMED = {
    "missing field": (_drop_mass, r"bodies\[3\]: missing field 'mass'"),
    "wrong body order": (_swap_bodies, r"bodies\[4\]: name must be 'coupler_a'"),
    "non-PD inertia": (_non_pd_inertia, r"bodies\[2\]: inertia tensor is not positive definite"),
    "negative moment": (_negative_moment, r"bodies\[6\]: inertia tensor is not positive definite"),
    "non-numeric mass": (
        _text_mass,
        r"bodies\[0\]: field 'mass' must be a finite number, got 'heavy'",
    ),
    "NaN in com": (_nan_com, r"bodies\[7\]: field 'com'\[1\] must be a finite number"),
    "com of length 2": (_short_com, r"bodies\[1\]: field 'com' must be a list of 3 numbers"),
    "seven bodies": (_seven_bodies, r"'bodies' must list the 8 bodies"),
    "missing psi0": (_no_psi0, r"missing field 'psi0'"),
    "non-numeric psi0": (_text_psi0, r"field 'psi0' must be a finite number"),
    "zero mass": (_zero_mass, r"bodies\[5\]: field 'mass' must be > 0"),
    "inherits unknown set": (_inherits_unknown, r"inherits unknown parameter set 'cadd'"),
    "inherits, 7 masses": (_inherits_bad_masses, r"field 'masses' must be a list of 8 numbers"),
    "inherits, negative mass": (
        _inherits_negative_mass,
        r"body insertion_carriage mass must be > 0",
    ),
    "boolean moment": (_bool_inertia, r"field 'ixx' must be a finite number, got True"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_parameter_file_is_rejected_naming_the_field(
    case, mechanism, raw_mechanism, tmp_path
):
    mutate, pattern = MALFORMED[case]
    entry = cad_entry(raw_mechanism)
    mutate(entry)
    path = write_yaml(tmp_path / "bad.yaml", entry)
    with pytest.raises(ParameterSetError, match=pattern) as info:
        ConsoleModel.load(params=str(path), mechanism=mechanism)
    assert str(path) in str(info.value), "the error must name the file"


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("bodies: [unclosed\n", "is not valid YAML"),
        ("- just\n- a list\n", "must hold a YAML mapping"),
        ("", "must hold a YAML mapping"),
    ],
)
def test_parameter_file_that_is_not_a_mapping_is_rejected(text, pattern, mechanism, tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ParameterSetError, match=pattern):
        mechanism.parameter_set(path)


# ---------------------------------------------------------------------------- parameter files by path
def test_a_file_with_the_layout_of_an_entry_loads_like_the_entry(
    mechanism, raw_mechanism, tmp_path
):
    """A copy of the cad entry saved to a file gives the same model as the name 'cad'."""
    path = write_yaml(tmp_path / "cad_copy.yaml", cad_entry(raw_mechanism))
    by_path, by_name = ConsoleModel.load(params=path), ConsoleModel.load(params="cad")
    assert by_path.params.name == "candidate"
    q, qd = np.array([0.2, 0.4, -0.01]), np.array([0.3, -0.5, 0.02])
    for a, b in zip(by_path.dynamics_terms(q, qd), by_name.dynamics_terms(q, qd)):
        np.testing.assert_array_equal(a, b)


def test_a_file_that_inherits_loads_like_the_identified_entry(mechanism, raw_mechanism, tmp_path):
    entry = {"name": "identified_copy", **raw_mechanism["parameter_sets"]["identified"]}
    path = write_yaml(tmp_path / "identified_copy.yml", entry)
    loaded, named = mechanism.parameter_set(path), mechanism.parameter_set("identified")
    assert loaded.psi0 == named.psi0
    np.testing.assert_array_equal(loaded.masses(), named.masses())


def test_a_saved_set_loads_back_the_same_way(mechanism, tmp_path):
    """What identification will do: perturb a set, save it, load it by path.

    Checked three ways: the typed fields round-trip exactly; the Pinocchio model of the saved file
    equals the model of the perturbed set; and the independent implementation (which reads the
    raw YAML itself) agrees with that model, so the file's layout is the documented one.
    """
    base = mechanism.parameter_set("identified")
    rng = np.random.default_rng(7)
    bodies = tuple(
        type(body)(**{**body.__dict__, "mass": float(body.mass * rng.uniform(0.8, 1.2))})
        for body in base.bodies
    )
    perturbed = type(base)(
        name="identified_2027", description="re-identified", psi0=-0.45, bodies=bodies, source=""
    )
    path = save_parameter_set(perturbed, tmp_path / "identified_2027.yaml")
    loaded = mechanism.parameter_set(path)
    assert (
        loaded.name == "identified_2027"
        and loaded.description == "re-identified"
        and loaded.psi0 == -0.45
    )
    for a, b in zip(loaded.bodies, perturbed.bodies):
        assert (a.name, a.mass, a.ixx, a.iyy, a.izz, a.ixy, a.ixz, a.iyz) == (
            b.name,
            b.mass,
            b.ixx,
            b.iyy,
            b.izz,
            b.ixy,
            b.ixz,
            b.iyz,
        )
        np.testing.assert_array_equal(a.com, b.com)
    model = ConsoleModel.load(params=str(path))
    direct = ConsoleModel(mechanism, perturbed, generate_urdf(mechanism, perturbed))
    spec = SpecDynamics.load(str(path))
    q, qd = np.array([-0.3, 0.7, 0.012]), np.array([1.0, -2.0, 0.05])
    for a, b in zip(model.dynamics_terms(q, qd), direct.dynamics_terms(q, qd)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(model.mass_matrix(q), spec.mass_matrix(q), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.gravity(q), spec.gravity(q), rtol=1e-12, atol=1e-15)
    # and it differs from the set it was derived from (the perturbation is not lost)
    assert not np.allclose(model.gravity(q), ConsoleModel.load("identified").gravity(q), rtol=1e-3)


def test_saving_to_an_unwritable_place_is_a_config_error(mechanism, tmp_path):
    with pytest.raises(ConfigError, match="cannot write"):
        save_parameter_set(mechanism.parameter_set("cad"), tmp_path / "no_such_folder" / "x.yaml")


# ---------------------------------------------------------------------------- malformed mechanism.yaml
def _mechanism_case(raw, case):
    if case == "missing geometry field":
        del raw["geometry"]["l3"]
    elif case == "negative length":
        raw["geometry"]["l5"] = -0.07
    elif case == "text gravity":
        raw["gravity"] = "9.81 m/s^2"
    elif case == "joint order":
        raw["joints"] = ["psi", "phi", "d"]
    elif case == "workspace inverted":
        raw["workspace"]["lower"][2] = 0.02
    elif case == "no parameter sets":
        raw["parameter_sets"] = {}
    elif case == "negative friction":
        raw["joint_losses"]["viscous"][1] = -0.1


MECHANISM_CASES = {
    "missing geometry field": r"geometry: missing field 'l3'",
    "negative length": r"geometry: field 'l5' must be > 0",
    "text gravity": r"field 'gravity' must be a finite number",
    "joint order": r"joints must be \['phi', 'psi', 'd'\]",
    "workspace inverted": r"workspace lower .* must be below upper",
    "no parameter sets": r"parameter_sets must be a non-empty mapping",
    "negative friction": r"joint_losses: field 'viscous' must be >= 0",
}


@pytest.mark.parametrize("case", list(MECHANISM_CASES))
def test_malformed_mechanism_yaml_is_rejected_naming_the_field(case, raw_mechanism, tmp_path):
    raw = copy.deepcopy(raw_mechanism)
    _mechanism_case(raw, case)
    path = write_yaml(tmp_path / "mechanism.yaml", raw)
    with pytest.raises(ConfigError, match=MECHANISM_CASES[case]) as info:
        MechanismConfig.load(path)
    assert str(path) in str(info.value)


def test_inherits_loop_is_rejected(raw_mechanism, tmp_path):
    raw = copy.deepcopy(raw_mechanism)
    raw["parameter_sets"]["a"] = {"inherits": "b"}
    raw["parameter_sets"]["b"] = {"inherits": "a"}
    mechanism = MechanismConfig.load(write_yaml(tmp_path / "mechanism.yaml", raw))
    with pytest.raises(ParameterSetError, match="'inherits' loops through 'a'"):
        mechanism.parameter_set("a")


def test_missing_mechanism_yaml_names_the_path(tmp_path):
    with pytest.raises(ConfigError, match="cannot read .*absent.yaml"):
        MechanismConfig.load(tmp_path / "absent.yaml")


# ---------------------------------------------------------------------------- console.yaml
@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (
            lambda raw: raw["calibration"].update(dac_full_scale_code=40000),
            "dac_full_scale_code must be an integer",
        ),
        (
            lambda raw: raw["calibration"].update(torque_constant=[0.0255, 0.0, 0.019]),
            "torque_constant must be > 0",
        ),
        (
            lambda raw: raw["limits"].update(effort=[0.5, 0.5]),
            "field 'effort' must be a list of 3 numbers",
        ),
        (lambda raw: raw.pop("limits"), "missing field 'limits'"),
    ],
)
def test_malformed_console_yaml_is_rejected(mutate, pattern, tmp_path):
    raw = yaml.safe_load((CONFIG / "console.yaml").read_text(encoding="utf-8"))
    mutate(raw)
    with pytest.raises(ConfigError, match=pattern):
        ConsoleConfig.load(write_yaml(tmp_path / "console.yaml", raw))


def test_console_calibration_matches_the_spec():
    cal = ConsoleConfig.load().calibration
    # One count: 0.628 mrad on phi/psi, 1.53 um on d (console.md).
    np.testing.assert_allclose(cal.joint_per_count, [6.283e-4, 6.283e-4, 1.534e-6], rtol=1e-3)
    np.testing.assert_allclose(cal.motor_torque_per_effort[:2], [0.2, 0.2])  # tau / n, n = 5


# ------------------------------------------------ console.yaml against the spec (issue 26, item 7)
SPEC_DIR = REPO / "docs" / "spec"


def _console_raw() -> dict:
    return yaml.safe_load((CONFIG / "console.yaml").read_text(encoding="utf-8"))


@pytest.mark.parametrize(
    "mutate, key",
    [
        # the rated DAC cap on d became about 50 N
        (lambda raw: raw["limits"].update(effort=[5.0, 5.0, 50.0]), "limits.effort"),
        (lambda raw: raw["limits"].update(velocity=[35.0, 3.49, 0.1]), "limits.velocity"),
        # "5 N" became about 50 N at the board
        (
            lambda raw: raw["calibration"].update(full_scale_current=[0.4, 0.4, 0.2]),
            "calibration.full_scale_current",
        ),
        # an encoder scale in the file: the guards saw a quarter of every angle and speed
        (
            lambda raw: raw["calibration"].update(counts_per_motor_rev=[8000, 8000, 8192]),
            "calibration.counts_per_motor_rev",
        ),
        (
            lambda raw: raw["calibration"]["joint_per_motor_rev"].__setitem__(2, 0.0015),
            "calibration.joint_per_motor_rev",
        ),
        (
            lambda raw: raw["calibration"].update(dac_full_scale_code=16000),
            "calibration.dac_full_scale_code",
        ),
    ],
)
def test_console_yaml_that_would_blind_a_guard_or_raise_the_force_is_refused(
    mutate, key, tmp_path
):
    raw = _console_raw()
    mutate(raw)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as refused:
        ConsoleConfig.load(write_yaml(tmp_path / "console.yaml", raw))
    assert "docs/spec/" in str(refused.value)


def test_console_yaml_limits_may_be_lowered_and_the_torque_constant_is_an_assumption(tmp_path):
    """Lower ratings load; a torque constant other than the spec's assumption loads too, and the
    rated DAC cap then never passes the spec's rated current (console.md's formula written out)."""
    from arash_driver.settings import rated_dac_limit

    raw = _console_raw()
    raw["limits"].update(effort=[0.2, 0.2, 2.0], velocity=[1.0, 1.0, 0.05])
    lowered = ConsoleConfig.load(write_yaml(tmp_path / "lowered.yaml", raw))
    assert lowered.effort_limit.tolist() == [0.2, 0.2, 2.0]
    raw = _console_raw()
    raw["calibration"]["torque_constant"] = [0.0255 / 2, 0.0255 * 2, 0.0190 / 3]
    weak = ConsoleConfig.load(write_yaml(tmp_path / "weak.yaml", raw))
    # console.md: current = (tau / n or f lead / 2 pi) / k_t, dac = 32767 current / full scale
    spec_cap = np.floor(
        32767
        * np.array(
            [
                0.5 / 5 / 0.0255 / 4.0,
                0.5 / 5 / 0.0255 / 4.0,
                5 * 0.00314159 / (2 * np.pi) / 0.0190 / 2.0,
            ]
        )
        + 1e-9
    )
    own_cap = np.floor(
        32767
        * np.array(
            [
                0.5 / 5 / (0.0255 / 2) / 4.0,
                0.5 / 5 / (0.0255 * 2) / 4.0,
                5 * 0.00314159 / (2 * np.pi) / (0.0190 / 3) / 2.0,
            ]
        )
        + 1e-9
    )
    own_cap = np.minimum(own_cap, 32767)
    cap = rated_dac_limit(weak)
    assert list(cap) == np.minimum(spec_cap, own_cap).astype(int).tolist()
    assert cap[0] == spec_cap[0] < own_cap[0] and cap[1] == own_cap[1] < spec_cap[1]


def test_the_spec_module_is_the_spec():
    """arash_dynamics.console_spec against the text of console.md and protocol.md."""
    import math
    import re

    from arash_dynamics import console_spec as spec

    console = (SPEC_DIR / "console.md").read_text(encoding="utf-8")
    protocol = (SPEC_DIR / "protocol.md").read_text(encoding="utf-8")
    rows = {
        axis: [cell.strip() for cell in line.split("|")[1:-1]]
        for line in console.splitlines()
        for axis in ("phi", "psi", "d")
        if line.startswith(f"| {axis} ")
    }
    for i, axis in enumerate(("phi", "psi", "d")):
        motor, encoder, transmission, kt, full_scale = rows[axis][1:]
        counts = int(re.search(r"\((\d+) counts/rev x4\)", encoder).group(1)) if i == 0 else None
        cpt = int(re.search(r"(\d+) CPT", encoder).group(1))
        assert spec.COUNTS_PER_MOTOR_REV[i] == 4 * cpt and (counts is None or counts == 4 * cpt)
        assert spec.TORQUE_CONSTANT[i] == float(re.match(r"([\d.]+) N m/A", kt).group(1))
        assert spec.FULL_SCALE_CURRENT[i] == float(re.match(r"([\d.]+) A", full_scale).group(1))
        if axis == "d":
            lead_mm = float(re.search(r"([\d.]+) mm of d per motor rev", transmission).group(1))
            assert spec.JOINT_PER_MOTOR_REV[i] == pytest.approx(lead_mm / 1000, rel=1e-12)
        else:
            assert float(re.match(r"n = (\d+)", transmission).group(1)) == spec.GEAR_RATIO
            assert spec.JOINT_PER_MOTOR_REV[i] == 2 * math.pi / spec.GEAR_RATIO
    rated = re.search(
        r"\|tau_phi\|, \|tau_psi\| <= ([\d.]+) N m, \|f_d\| <= ([\d.]+) N",
        " ".join(console.split()),
    )
    assert spec.RATED_EFFORT == (float(rated.group(1)),) * 2 + (float(rated.group(2)),)
    speed = re.search(
        r"joint speed <= (\d+) deg/s \(phi, psi\), (\d+) mm/s \(d\)", " ".join(console.split())
    )
    assert spec.RATED_VELOCITY == pytest.approx(
        (math.radians(float(speed.group(1))),) * 2 + (float(speed.group(2)) / 1000,), rel=1e-15
    )
    flat = " ".join(protocol.split())
    assert (
        "over UDP at 1 kHz" in flat and "Every 1000 us tick" in flat and spec.TICK_PERIOD == 1e-3
    )
    assert f"on the {spec.WATCHDOG_TICKS}th consecutive tick without a new valid COMMAND" in flat
    assert "10 per second" in flat and spec.KEEPALIVE_PERIOD == 1 / 10
    assert f"-{spec.DAC_FULL_SCALE_CODE}..{spec.DAC_FULL_SCALE_CODE} = -full scale" in flat
    # and console.yaml, as it is, passes (it is the spec's)
    assert ConsoleConfig.load().effort_limit.tolist() == list(spec.RATED_EFFORT)
