"""The driver's settings (console.yaml, mechanism.yaml, driver.yaml and parameters) and the
native DriverConfig built from them: defaults, bounds at their edges, named refusals, the
directed broadcast, the encoder scale's loopback pairing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arash_driver import _native
from arash_driver.protocol import (
    STATUS_ESTOP,
)
from arash_driver.settings import (
    DriverCoreError,
    DriverSettings,
    core_config,
    default_parameters,
    driver_parameters_path,
    load_parameters_file,
    rated_dac_limit,
)
from arash_dynamics.config import ConsoleConfig, MechanismConfig

from fixtures.driver_logic import (
    CPR,
    KT,
    FULL_SCALE,
    RATED_EFFORT,
    Feed,
    console_md_effort_per_code,
    driver_config,
)


# ------------------------------------------------------------------ settings
def test_defaults_come_from_console_and_mechanism_yaml():
    console, mechanism = ConsoleConfig.load(), MechanismConfig.load()
    settings, config = driver_config()
    np.testing.assert_array_equal(settings.effort_limit, console.effort_limit)
    np.testing.assert_array_equal(settings.velocity_limit, console.velocity_limit)
    np.testing.assert_array_equal(settings.joint_lower, mechanism.workspace_lower)
    np.testing.assert_array_equal(settings.joint_upper, mechanism.workspace_upper)
    np.testing.assert_array_equal(
        settings.calibration.counts_per_motor_rev, console.calibration.counts_per_motor_rev
    )
    assert settings.command_timeout_ticks == 10
    # driver.yaml is a ROS 2 params file and does not repeat console.yaml's numbers
    params = load_parameters_file(driver_parameters_path())
    assert "effort_limit" not in params and "counts_per_motor_rev" not in params
    assert params["board_port"] == 7701 and params["autostart"] is True
    assert set(params) < set(default_parameters())
    # ... and the native logic's configuration carries them (core_config)
    assert config.effort_limit == console.effort_limit.tolist()
    assert config.velocity_limit == console.velocity_limit.tolist()
    assert config.joint_lower == mechanism.workspace_lower.tolist()
    assert config.joint_upper == mechanism.workspace_upper.tolist()
    assert config.counts_per_motor_rev == CPR.tolist()
    assert (
        config.torque_constant == KT.tolist() and config.full_scale_current == FULL_SCALE.tolist()
    )
    assert (config.command_timeout, config.max_command_age, config.period) == (0.010, 3, 0.001)
    assert config.silence_disable == settings.silence_disable == 1.0
    # the rated cap: the largest code whose effort (console.md) is within the rated effort
    expected_cap = np.floor(RATED_EFFORT / console_md_effort_per_code() + 1e-9).astype(int)
    assert config.rated_dac_limit == tuple(expected_cap.tolist()) == rated_dac_limit(console)
    assert np.all(expected_cap * console_md_effort_per_code() <= RATED_EFFORT)
    assert np.all((expected_cap + 1) * console_md_effort_per_code() > RATED_EFFORT)


def test_encoder_scale_multiplies_counts_per_rev():
    settings, config = driver_config({"encoder_scale": 4})
    np.testing.assert_array_equal(settings.calibration.counts_per_motor_rev, [8000, 8000, 8192])
    assert config.counts_per_motor_rev == [8000.0, 8000.0, 8192.0]
    feed = Feed(encoder_scale=4)
    sample = feed.state(counts=(1000, 0, 0))
    assert sample["position"][0] == pytest.approx(1000 * 2 * math.pi / 5 / 8000, rel=1e-15)


def test_limits_may_be_lowered_never_raised():
    lowered = DriverSettings.from_parameters(
        {"effort_limit": [0.2, 0.2, 2.0], "joint_upper": [0.5, 0.5, 0.01]}
    )
    assert lowered.effort_limit.tolist() == [0.2, 0.2, 2.0]
    assert core_config(lowered).driver.effort_limit == [0.2, 0.2, 2.0]
    with pytest.raises(DriverCoreError, match="effort_limit"):
        DriverSettings.from_parameters({"effort_limit": [0.6, 0.5, 5.0]})
    with pytest.raises(DriverCoreError, match="velocity_limit"):
        DriverSettings.from_parameters({"velocity_limit": [10.0, 1.0, 0.1]})
    with pytest.raises(DriverCoreError, match="workspace"):
        DriverSettings.from_parameters({"joint_upper": [1.0, 1.0, 0.016]})


@pytest.mark.parametrize(
    "params, word",
    [
        ({"no_such_parameter": 1}, "unknown"),
        ({"effort_limit": [0.1, 0.1]}, "effort_limit"),
        ({"effort_limit": [0.1, float("nan"), 1.0]}, "effort_limit"),
        ({"board_port": 0}, "board_port"),
        ({"lockstep": "yes"}, "lockstep"),
        ({"encoder_scale": 0}, "encoder_scale"),
        ({"stamp_history": 2}, "stamp_history"),
        ({"measured_js_history": 0}, "measured_js_history"),
        ({"command_timeout": -1.0}, "command_timeout"),
        ({"silence_disable": 0.0}, "silence_disable"),
        (
            {"velocity_filter_frequency": [50.0, 600.0, 50.0]},
            "Nyquist",
        ),  # an unstable observer at 1 kHz
        ({"guard_margin": [1.0, 0.0, 0.0]}, "guard_margin"),
        # the calibration is console.yaml's (issue 11): an override is refused, naming the file
        ({"torque_constant": [0.0255, 0.0255, 0.00125]}, "torque_constant.*console.yaml"),
        ({"counts_per_motor_rev": [2000, 2000, 4096]}, "counts_per_motor_rev"),
        ({"dac_full_scale_code": 16000}, "dac_full_scale_code"),
        # issue 26 item 7: values that blind a guard are refused, naming the key
        ({"period": 0.004}, "parameter period"),  # the speed guard saw a quarter of the speed
        ({"velocity_filter_frequency": [0.01, 0.01, 0.01]}, "velocity_filter_frequency"),
        ({"velocity_filter_damping": 50.0}, "velocity_filter_damping"),
        ({"command_timeout": 1e9}, "parameter command_timeout"),
        ({"max_command_age": 1000}, "parameter max_command_age"),
        ({"silence_disable": 1e9}, "parameter silence_disable"),
        ({"link_timeout": 1e9}, "parameter link_timeout"),
        ({"lockstep_link_timeout": 1e9}, "parameter lockstep_link_timeout"),
        ({"enable_timeout": 1e9}, "parameter enable_timeout"),
        ({"keepalive_period": 1e9}, "parameter keepalive_period"),
        ({"lockstep_wait": 1e9}, "parameter lockstep_wait"),
        ({"clock_window": 1e9}, "parameter clock_window"),
        ({"diagnostics_period": 1e9}, "parameter diagnostics_period"),
        ({"log_throttle": 1e9}, "parameter log_throttle"),
        ({"stamp_history": 1 << 20}, "parameter stamp_history"),  # 2.08 ms per lookup
        ({"measured_js_history": 1 << 20}, "parameter measured_js_history"),
        ({"encoder_scale": 1 << 16}, "parameter encoder_scale"),
        ({"local_host": "0.0.0.0"}, "parameter local_host.*unspecified"),
        ({"board_host": "0.0.0.0"}, "parameter board_host.*unspecified"),
        ({"board_host": "255.255.255.255"}, "parameter board_host.*broadcast"),
        ({"board_host": "239.1.2.3"}, "parameter board_host.*multicast"),
        ({"local_host": "224.0.0.1"}, "parameter local_host.*multicast"),
        # the emulator's pairing is on loopback only: on a real board (TEST-NET-1 here) it is refused
        ({"encoder_scale": 4, "board_host": "192.0.2.1"}, "parameter encoder_scale.*loopback"),
    ],
)
def test_bad_parameters_are_named(params, word):
    with pytest.raises(DriverCoreError, match=word):
        _native.DriverLogic(core_config(DriverSettings.from_parameters(params)).driver)


@pytest.mark.slow
def test_the_guards_bounds_hold_at_their_edges():
    """Every bound of settings.UPPER_BOUNDS and the velocity observer's lag: the bound itself
    passes, just past it is refused (so the table is what is enforced), and the defaults pass."""
    from arash_driver.settings import UPPER_BOUNDS, WATCHDOG_TIME, velocity_filter_lag

    assert WATCHDOG_TIME == 0.020  # protocol.md rule 4: 20 ticks of 1 ms
    defaults = DriverSettings.from_parameters()
    for key, (bound, _why) in UPPER_BOUNDS.items():
        assert getattr(defaults, key) <= bound, key
        integer = isinstance(getattr(defaults, key), int)
        DriverSettings.from_parameters({key: int(bound) if integer else float(bound)})
        past = int(bound) + 1 if integer else float(bound) * (1 + 1e-6)
        with pytest.raises(DriverCoreError, match=f"parameter {key} "):
            DriverSettings.from_parameters({key: past})
    # the lag 2 zeta / omega_n of the tracking observer: 4.5 ms at 50 Hz, 0.707
    assert velocity_filter_lag([50.0], 0.7071067811865476)[0] == pytest.approx(
        2 * 0.7071067811865476 / (2 * math.pi * 50.0)
    )
    edge = 2 * 0.7071067811865476 / (2 * math.pi * WATCHDOG_TIME)  # Hz: lag = watchdog time
    DriverSettings.from_parameters({"velocity_filter_frequency": [edge * 1.001] * 3})
    with pytest.raises(DriverCoreError, match="velocity_filter_frequency"):
        DriverSettings.from_parameters({"velocity_filter_frequency": [50.0, edge * 0.999, 50.0]})


def test_the_emulators_encoder_scale_pairing_is_kept_on_loopback():
    settings = DriverSettings.from_parameters({"encoder_scale": 4, "board_host": "localhost"})
    assert core_config(settings).driver.counts_per_motor_rev == [8000.0, 8000.0, 8192.0]


def _local_broadcast_addresses() -> list[str]:
    """The directed broadcast addresses of this host's interfaces (``ip -4 -o addr``)."""
    import shutil
    import subprocess

    if shutil.which("ip") is None:
        return []
    out = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    return [line.split(" brd ")[1].split()[0] for line in out.splitlines() if " brd " in line]


def test_a_directed_broadcast_board_host_is_refused():
    """The kernel knows a subnet's broadcast address (connect() without SO_BROADCAST: EACCES)."""
    addresses = _local_broadcast_addresses()
    if not addresses:
        pytest.skip("no interface with a broadcast address on this machine")
    with pytest.raises(DriverCoreError, match="board_host.*broadcast address of a local network"):
        core_config(DriverSettings.from_parameters({"board_host": addresses[0]}))


def test_operating_state_names_match_ros_common():
    from arash_dynamics import ros_common

    feed = Feed()
    assert feed.logic.operating_state == ros_common.STATE_DISABLED
    feed.enable()
    assert feed.logic.operating_state == ros_common.STATE_ENABLED
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == ros_common.STATE_FAULT
