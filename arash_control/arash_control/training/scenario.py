"""Training scenarios: both hands and the authority over time, so that tests and the demo are
reproducible. No rclpy.

A scenario (``config/training.yaml`` ``scenarios:``, or a YAML file holding one such mapping and
an optional ``name``)::

    duration: 30.0                      # s
    trainer: {path: tracking}           # overrides of hands.trainer ...
    trainee: passive                    # ... or the name of a hand of `hands:`
    authority: [{t: 0.0, a: 1.0}, {t: 10.0, a: 0.5}]

A hand entry that is a mapping overrides the role's hand (``hands.trainer`` / ``hands.trainee``;
``hand: NAME`` starts from another entry of ``hands:``); a missing entry is the role's hand. The
authority schedule starts at t = 0, its times increase and stay within the duration, each a in
[0, 1]; the coupling node applies each value with ``authority.ramp_time``.

Raises :class:`~arash_dynamics.config.ConfigError` naming the bad key and value.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from arash_dynamics.config import ConfigError, check_number, load_yaml

from .hands import ROLES, HandConfig, HandSpec, training_path

_SCENARIO_KEYS = ("duration", "trainer", "trainee", "authority")


@dataclass(frozen=True)
class Scenario:
    """Both hands and the authority schedule ((t [s], a) pairs, t from 0 increasing)."""

    name: str
    duration: float
    trainer: HandSpec
    trainee: HandSpec
    authority: tuple[tuple[float, float], ...]

    def hand(self, role: str) -> HandSpec:
        """The hand of ``role`` (``trainer`` or ``trainee``).

        Raises:
            ConfigError: an unknown role.
        """
        if role not in ROLES:
            raise ConfigError(f"role must be one of {list(ROLES)}, got {role!r}")
        return self.trainer if role == "trainer" else self.trainee

    def authority_at(self, t: float) -> float:
        """The scheduled authority at ``t`` [s]: the last entry at or before t (the coupling node
        ramps between entries)."""
        value = self.authority[0][1]
        for start, a in self.authority:
            if start <= t:
                value = a
        return value

    def as_dict(self) -> dict[str, Any]:
        """The scenario as plain values (the session bag's metadata)."""
        return {
            "name": self.name,
            "duration": self.duration,
            "trainer": self.trainer.as_dict(),
            "trainee": self.trainee.as_dict(),
            "authority": [{"t": t, "a": a} for t, a in self.authority],
        }


def scenario_names(path: str | os.PathLike[str] | None = None) -> tuple[str, ...]:
    """The scenarios of ``config/training.yaml`` (or ``path``).

    Raises:
        ConfigError: the file or its ``scenarios`` block is missing or malformed.
    """
    return tuple(_scenarios(load_yaml(path or training_path()), str(path or training_path())))


def _scenarios(raw: Mapping[str, Any], where: str) -> Mapping[str, Any]:
    scenarios = raw.get("scenarios")
    if not isinstance(scenarios, Mapping):
        raise ConfigError(f"{where}: 'scenarios' must be a mapping of named scenarios")
    return scenarios


def _hand(raw: Any, role: str, hands: HandConfig, where: str) -> HandSpec:
    if raw is None:
        return hands.hands[role]
    if isinstance(raw, str):
        if raw not in hands.hands:
            raise ConfigError(f"{where}: unknown hand {raw!r}; use one of {sorted(hands.hands)}")
        return hands.hands[raw]
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where} must be a hand name or a mapping of overrides, got {raw!r}")
    overrides = dict(raw)
    base_name = overrides.pop("hand", role)
    if base_name not in hands.hands:
        raise ConfigError(
            f"{where}: 'hand': unknown hand {base_name!r}; use one of {sorted(hands.hands)}"
        )
    return HandSpec.from_mapping(overrides, where, base=hands.hands[base_name])


def _authority(raw: Any, duration: float, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where} must be a non-empty list of {{t: s, a: value}}, got {raw!r}")
    out: list[tuple[float, float]] = []
    for index, entry in enumerate(raw):
        at = f"{where}[{index}]"
        if not isinstance(entry, Mapping) or set(entry) != {"t", "a"}:
            raise ConfigError(f"{at} must be a mapping {{t: s, a: value}}, got {entry!r}")
        t = check_number(entry["t"], f"{at}: 't'", nonnegative=True)
        a = check_number(entry["a"], f"{at}: 'a'")
        if not 0.0 <= a <= 1.0:
            raise ConfigError(f"{at}: 'a' must be in [0, 1], got {entry['a']!r}")
        if index == 0 and t != 0.0:
            raise ConfigError(f"{at}: the schedule must start at t: 0, got {entry['t']!r}")
        if out and t <= out[-1][0]:
            raise ConfigError(f"{at}: 't' must increase, got {entry['t']!r} after {out[-1][0]!r}")
        if t > duration:
            raise ConfigError(f"{at}: 't' {entry['t']!r} lies past the duration {duration} s")
        out.append((t, a))
    return tuple(out)


def parse_scenario(raw: Any, name: str, hands: HandConfig, where: str) -> Scenario:
    """One scenario mapping (see the module docstring).

    Raises:
        ConfigError: a missing or unknown key or a bad value, naming it.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where} must be a mapping with {list(_SCENARIO_KEYS)}, got {raw!r}")
    fields = {key: value for key, value in raw.items() if key != "name"}
    unknown = sorted(set(fields) - set(_SCENARIO_KEYS))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {unknown}; a scenario has {list(_SCENARIO_KEYS)}"
        )
    for key in ("duration", "authority"):
        if key not in fields:
            raise ConfigError(f"{where}: missing key '{key}'")
    duration = check_number(fields["duration"], f"{where}: 'duration'", positive=True)
    return Scenario(
        name=name,
        duration=duration,
        trainer=_hand(fields.get("trainer"), "trainer", hands, f"{where}: 'trainer'"),
        trainee=_hand(fields.get("trainee"), "trainee", hands, f"{where}: 'trainee'"),
        authority=_authority(fields["authority"], duration, f"{where}: 'authority'"),
    )


def load_scenario(
    name_or_path: str | os.PathLike[str], *, config: str | os.PathLike[str] | None = None
) -> Scenario:
    """A scenario by name (``scenarios:`` of ``config/training.yaml``, or of ``config``) or from
    a YAML file of the same schema (a path: it names an existing file, or ends in .yaml/.yml).
    The hands resolve against the ``hands:`` block of the configuration.

    Raises:
        ConfigError: an unknown name, a file that cannot be read, or a malformed scenario,
            naming the key and value.
    """
    config_path = Path(config) if config is not None else training_path()
    raw_config = load_yaml(config_path)
    hands = HandConfig.from_mapping(raw_config, str(config_path))
    text = os.fspath(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        raw = load_yaml(path)
        name = raw.get("name", path.stem)
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{path}: 'name' must be a non-empty string, got {name!r}")
        return parse_scenario(raw, name, hands, str(path))
    scenarios = _scenarios(raw_config, str(config_path))
    if text not in scenarios:
        raise ConfigError(
            f"unknown scenario {text!r}: use one of {sorted(scenarios)} or a YAML file"
        )
    return parse_scenario(scenarios[text], text, hands, f"{config_path}: scenarios.{text}")
