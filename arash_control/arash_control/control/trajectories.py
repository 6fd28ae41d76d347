"""Joint-space reference trajectories of the console: analytic q, qd, qdd. No rclpy.

Every trajectory maps a time ``t`` [s] (from its own start) to a :class:`TrajectorySample`
``(q, qd, qdd)`` of arrays (3,) in ``[phi, psi, d]`` order, SI units (rad, m, per s, per s^2).

* :class:`Sinusoid`, :class:`FourierSeries`: the spec's reference trajectories
  (``config/trajectories.yaml``, read by :func:`load_trajectory`);
* :class:`Quintic`: point-to-point move between two full states (q, qd, qdd) in a given time;
  :func:`plan_move` picks the time from the distance and the speed and acceleration limits;
* :class:`Hold`: a constant pose;
* :class:`Sequence`: segments one after the other (e.g. "move to the start, then track"); it
  refuses a position, velocity or acceleration step between segments;
* :class:`Shifted`: a trajectory that starts later (its start state until then).

Raises :class:`TrajectoryError` (a ``ValueError``) naming the bad input.
"""

from __future__ import annotations

import abc
import math
from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from arash_dynamics.config import JOINT_NAMES, ConfigError, config_dir, load_yaml, number, vector
from arash_dynamics.model import ModelInputError, joint_vector

#: Names :func:`load_trajectory` knows (the entries of ``config/trajectories.yaml``).
TRAJECTORY_NAMES: tuple[str, ...] = ("tracking", "validation", "cross_validation", "excitation")


class TrajectoryError(ValueError):
    """A trajectory name, parameter or construction is invalid; the message names it."""


class TrajectorySample(NamedTuple):
    """Desired joint state at one instant: position, velocity, acceleration, arrays (3,)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


def _vec(value: Any, name: str, length: int = 3) -> np.ndarray:
    try:
        return joint_vector(value, name, length).copy()
    except ModelInputError as exc:
        raise TrajectoryError(str(exc)) from exc


def _time(t: float) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise TrajectoryError(f"time must be finite, got {t}")
    return t


class Trajectory(abc.ABC):
    """A joint-space trajectory: ``sample(t)`` for ``t >= 0`` [s].

    ``duration`` is ``inf`` for one that never ends (periodic, hold); past a finite duration a
    trajectory reports its final state. ``period`` is the common period of a periodic one
    (``inf`` if it has none): the limit checks sample one period of it.
    """

    duration: float = math.inf
    period: float = math.inf
    name: str = ""

    @abc.abstractmethod
    def sample(self, t: float) -> TrajectorySample:
        """Desired state at time ``t`` [s] since the trajectory's start.

        Raises:
            TrajectoryError: ``t`` is not finite.
        """

    def sample_many(self, times) -> TrajectorySample:
        """Desired states at many times: arrays (N, 3). The default loops over :meth:`sample`."""
        samples = [self.sample(t) for t in np.asarray(times, dtype=float)]
        return TrajectorySample(
            *(np.array([s[i] for s in samples]).reshape(-1, 3) for i in range(3))
        )

    @property
    def start(self) -> TrajectorySample:
        """The state at t = 0."""
        return self.sample(0.0)

    @property
    def end(self) -> TrajectorySample:
        """The state at ``duration`` (finite trajectories only).

        Raises:
            TrajectoryError: the trajectory never ends.
        """
        if not math.isfinite(self.duration):
            raise TrajectoryError(
                f"trajectory {self.name or type(self).__name__} has no end (duration inf)"
            )
        return self.sample(self.duration)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, duration={self.duration})"


def _common_period(omega: np.ndarray) -> float:
    """Smallest T with every ``omega_i T`` a multiple of 2 pi (ratios up to 1/100), else inf."""
    nonzero = omega[omega != 0.0]
    if nonzero.size == 0:
        return math.inf
    base = float(np.abs(nonzero).min())
    ratios = [Fraction(float(abs(w)) / base).limit_denominator(100) for w in nonzero]
    if any(abs(float(r) - abs(w) / base) > 1e-9 for r, w in zip(ratios, nonzero)):
        return math.inf
    denominator = math.lcm(*(r.denominator for r in ratios))
    # omega_i = base * n_i / denominator: all are multiples of base / denominator.
    return 2.0 * math.pi * denominator / base


class Sinusoid(Trajectory):
    """``q_i(t) = offset_i + amplitude_i sin(omega_i t + phase_i)`` per joint.

    Args (keyword-only): amplitude, omega [rad/s], phase [rad], offset: arrays (3,);
    duration [s] (default inf: periodic); name.

    Raises:
        TrajectoryError: a malformed vector, a negative omega, or a non-positive duration.
    """

    def __init__(
        self,
        *,
        amplitude,
        omega,
        phase,
        offset,
        duration: float = math.inf,
        name: str = "sinusoid",
    ):
        self.amplitude = _vec(amplitude, "amplitude")
        self.omega = _vec(omega, "omega")
        self.phase = _vec(phase, "phase")
        self.offset = _vec(offset, "offset")
        if np.any(self.omega < 0):
            raise TrajectoryError(f"omega must be >= 0, got {self.omega.tolist()}")
        if not duration > 0:
            raise TrajectoryError(f"duration must be > 0, got {duration}")
        self.duration = float(duration)
        self.period = _common_period(self.omega)
        self.name = name

    def sample(self, t: float) -> TrajectorySample:
        t = min(_time(t), self.duration)
        angle = self.omega * t + self.phase
        s = np.sin(angle)
        aw = self.amplitude * self.omega
        return TrajectorySample(
            self.offset + self.amplitude * s, aw * np.cos(angle), -aw * self.omega * s
        )

    def sample_many(self, times) -> TrajectorySample:
        t = np.minimum(np.asarray(times, dtype=float).reshape(-1, 1), self.duration)
        angle = self.omega * t + self.phase
        s = np.sin(angle)
        aw = self.amplitude * self.omega
        return TrajectorySample(
            self.offset + self.amplitude * s, aw * np.cos(angle), -aw * self.omega * s
        )


class FourierSeries(Trajectory):
    """Finite Fourier series per joint (the spec's excitation form), period ``2 pi / wf``:

    ``q_i(t) = q0_i + sum_l (a_il/(l wf)) sin(l wf t) - (b_il/(l wf)) cos(l wf t)``, l = 1..L.

    Args (keyword-only): a, b: arrays (3, L) [rad/s or m/s]; q0: (3,); period [s];
    duration (default inf); name.

    Raises:
        TrajectoryError: shapes differ, a non-finite coefficient, a non-positive period.
    """

    def __init__(
        self, *, a, b, q0, period: float, duration: float = math.inf, name: str = "fourier"
    ):
        try:
            self.a = np.array(a, dtype=float)
            self.b = np.array(b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TrajectoryError(f"Fourier coefficients must be numeric: {exc}") from exc
        if (
            self.a.ndim != 2
            or self.a.shape[0] != 3
            or self.a.shape != self.b.shape
            or self.a.shape[1] < 1
        ):
            raise TrajectoryError(
                f"a and b must both have shape (3, L), got {self.a.shape} and {self.b.shape}"
            )
        if not (np.isfinite(self.a).all() and np.isfinite(self.b).all()):
            raise TrajectoryError("Fourier coefficients must be finite")
        self.q0 = _vec(q0, "q0")
        if not (math.isfinite(period) and period > 0):
            raise TrajectoryError(f"period must be a positive number, got {period}")
        if not duration > 0:
            raise TrajectoryError(f"duration must be > 0, got {duration}")
        self.period = float(period)
        self.duration = float(duration)
        self.wf = 2.0 * math.pi / self.period
        self.harmonics = np.arange(1, self.a.shape[1] + 1, dtype=float)
        self.name = name

    def sample(self, t: float) -> TrajectorySample:
        return TrajectorySample(*(x[0] for x in self.sample_many([_time(t)])))

    def sample_many(self, times) -> TrajectorySample:
        t = np.minimum(np.asarray(times, dtype=float).reshape(-1, 1, 1), self.duration)
        lw = self.harmonics * self.wf  # (L,)
        angle = lw * t  # (N, 1, L)
        s, c = np.sin(angle), np.cos(angle)
        q = self.q0 + np.sum((self.a * s - self.b * c) / lw, axis=2)
        qd = np.sum(self.a * c + self.b * s, axis=2)
        qdd = np.sum((-self.a * s + self.b * c) * lw, axis=2)
        return TrajectorySample(q, qd, qdd)


class Hold(Trajectory):
    """A constant pose ``q`` (zero velocity and acceleration), for ever."""

    def __init__(self, q, *, name: str = "hold"):
        self.q = _vec(q, "q")
        self.name = name
        self._zero = np.zeros(3)

    def sample(self, t: float) -> TrajectorySample:
        _time(t)
        return TrajectorySample(self.q.copy(), self._zero.copy(), self._zero.copy())


class Quintic(Trajectory):
    """Quintic polynomial per joint from one full state to another in ``duration`` seconds.

    ``q(0) = q0, qd(0) = qd0, qdd(0) = qdd0``, ``q(T) = q1, qd(T) = qd1, qdd(T) = qdd1``;
    past ``T`` it reports the state at ``T``.

    Raises:
        TrajectoryError: a malformed state or a non-positive duration.
    """

    def __init__(
        self,
        q0,
        q1,
        duration: float,
        *,
        qd0=None,
        qdd0=None,
        qd1=None,
        qdd1=None,
        name: str = "move",
    ):
        zero = np.zeros(3)
        q0, q1 = _vec(q0, "q0"), _vec(q1, "q1")
        qd0 = zero if qd0 is None else _vec(qd0, "qd0")
        qdd0 = zero if qdd0 is None else _vec(qdd0, "qdd0")
        qd1 = zero if qd1 is None else _vec(qd1, "qd1")
        qdd1 = zero if qdd1 is None else _vec(qdd1, "qdd1")
        if not (math.isfinite(duration) and duration > 0):
            raise TrajectoryError(f"move duration must be a positive number, got {duration}")
        T = float(duration)
        self.duration = T
        self.name = name
        # q(s) = sum c_k s^k with s = t in [0, T]; the three high coefficients from the end state.
        h = q1 - q0 - qd0 * T - 0.5 * qdd0 * T**2
        v = qd1 - qd0 - qdd0 * T
        a = qdd1 - qdd0
        c3 = (10.0 * h - 4.0 * v * T + 0.5 * a * T**2) / T**3
        c4 = (-15.0 * h + 7.0 * v * T - a * T**2) / T**4
        c5 = (6.0 * h - 3.0 * v * T + 0.5 * a * T**2) / T**5
        self.coefficients = np.array([q0, qd0, 0.5 * qdd0, c3, c4, c5])  # (6, 3)

    def sample(self, t: float) -> TrajectorySample:
        t = min(max(_time(t), 0.0), self.duration)
        c = self.coefficients
        q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
        qd = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])))
        qdd = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]))
        return TrajectorySample(q, qd, qdd)

    def sample_many(self, times) -> TrajectorySample:
        t = np.clip(np.asarray(times, dtype=float).reshape(-1, 1), 0.0, self.duration)
        c = self.coefficients
        q = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
        qd = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])))
        qdd = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]))
        return TrajectorySample(q, qd, qdd)


class Shifted(Trajectory):
    """``inner`` started ``delay`` seconds late; before that, ``inner``'s start state.

    Use it with a trajectory that starts at rest (otherwise the start velocity is reported
    while the position stands still).
    """

    def __init__(self, inner: Trajectory, delay: float):
        if not (math.isfinite(delay) and delay >= 0):
            raise TrajectoryError(f"delay must be a finite number >= 0, got {delay}")
        self.inner = inner
        self.delay = float(delay)
        self.duration = inner.duration + self.delay
        self.period = inner.period
        self.name = inner.name

    def sample(self, t: float) -> TrajectorySample:
        return self.inner.sample(max(_time(t) - self.delay, 0.0))


class Sequence(Trajectory):
    """Segments played one after the other; every segment but the last must end.

    Construction checks that each segment starts in the state the previous one ends in
    (position, velocity and acceleration within ``tolerance``): no steps.

    Raises:
        TrajectoryError: no segments, an endless segment before the last, or a step.
    """

    def __init__(self, segments, *, tolerance: float = 1e-9, name: str | None = None):
        segments = tuple(segments)
        if not segments:
            raise TrajectoryError("a sequence needs at least one segment")
        for index, segment in enumerate(segments[:-1]):
            if not math.isfinite(segment.duration):
                raise TrajectoryError(
                    f"segment {index} ({segment.name}) never ends: only the last may"
                )
            end, start = segment.end, segments[index + 1].start
            for field, a, b in zip(TrajectorySample._fields, end, start):
                gap = float(np.max(np.abs(a - b)))
                if gap > tolerance:
                    raise TrajectoryError(
                        f"step of {gap:.3g} in {field} between segment {index} ({segment.name}) "
                        f"and segment {index + 1} ({segments[index + 1].name})"
                    )
        self.segments = segments
        self.starts = np.cumsum([0.0] + [s.duration for s in segments[:-1]])
        self.duration = float(self.starts[-1] + segments[-1].duration)
        self.period = math.inf
        self.name = name if name is not None else " then ".join(s.name for s in segments)

    def segment_at(self, t: float) -> tuple[int, float]:
        """Index of the segment playing at ``t`` and the time within it."""
        index = int(np.searchsorted(self.starts, _time(t), side="right")) - 1
        index = max(index, 0)
        return index, t - float(self.starts[index])

    def sample(self, t: float) -> TrajectorySample:
        index, local = self.segment_at(t)
        return self.segments[index].sample(local)


def plan_move(
    start: TrajectorySample,
    target: TrajectorySample,
    *,
    velocity_limit,
    acceleration_limit,
    min_duration: float,
    samples: int = 200,
    max_iterations: int = 60,
) -> Quintic:
    """The quickest quintic (on a 10 % grid of durations) from ``start`` to ``target``.

    The duration begins at the rest-to-rest estimate ``max(1.875 |dq| / v_max,
    sqrt(5.77 |dq| / a_max), min_duration)`` and grows by 10 % until the move's sampled speed
    and acceleration stay within the limits (arrays (3,), SI units).

    Raises:
        TrajectoryError: malformed limits, or no duration satisfies them (the boundary velocity
            or acceleration itself exceeds a limit).
    """
    vmax = _vec(velocity_limit, "velocity_limit")
    amax = _vec(acceleration_limit, "acceleration_limit")
    if np.any(vmax <= 0) or np.any(amax <= 0):
        raise TrajectoryError("velocity and acceleration limits must be > 0")
    for label, state in (("start", start), ("target", target)):
        if np.any(np.abs(state.qd) > vmax) or np.any(np.abs(state.qdd) > amax):
            raise TrajectoryError(
                f"the move's {label} state already exceeds the limits: qd={np.round(state.qd, 6).tolist()}, "
                f"qdd={np.round(state.qdd, 6).tolist()}"
            )
    distance = np.abs(target.q - start.q)
    duration = max(
        float(np.max(1.875 * distance / vmax)),
        float(np.max(np.sqrt(5.7735 * distance / amax))),
        float(min_duration),
    )
    ratio = np.linspace(0.0, 1.0, samples)
    for _ in range(max_iterations):
        move = Quintic(
            start.q,
            target.q,
            duration,
            qd0=start.qd,
            qdd0=start.qdd,
            qd1=target.qd,
            qdd1=target.qdd,
        )
        sampled = move.sample_many(ratio * duration)
        if np.all(np.abs(sampled.qd) <= vmax) and np.all(np.abs(sampled.qdd) <= amax):
            return move
        duration *= 1.1
    raise TrajectoryError(
        f"no move from q={np.round(start.q, 6).tolist()} to q={np.round(target.q, 6).tolist()} "
        f"within the speed and acceleration limits"
    )


def stop_and_hold(state: TrajectorySample, *, deceleration, min_duration: float) -> Sequence:
    """Brake smoothly from ``state`` to rest (quintic) and hold the pose reached.

    The braking time is ``max(min_duration, max_i 1.875 |qd_i| / deceleration_i)`` and the pose
    reached ``q + qd T / 2`` (the quintic's natural stopping point for a rest end state with
    zero acceleration at both ends: no position step, no velocity step).
    """
    decel = _vec(deceleration, "deceleration")
    duration = max(float(min_duration), float(np.max(1.875 * np.abs(state.qd) / decel)))
    goal = state.q + 0.5 * state.qd * duration
    move = Quintic(state.q, goal, duration, qd0=state.qd, qdd0=state.qdd, name="stop")
    return Sequence([move, Hold(goal)], tolerance=1e-9)


# ---------------------------------------------------------------------------------- loading
def trajectories_path() -> Path:
    """``config/trajectories.yaml``."""
    return config_dir() / "trajectories.yaml"


def load_trajectory_config(path=None) -> dict[str, Mapping[str, Any]]:
    """The ``trajectories`` mapping of ``config/trajectories.yaml``.

    Raises:
        TrajectoryError: the file is missing or malformed.
    """
    path = Path(path) if path is not None else trajectories_path()
    try:
        raw = load_yaml(path)
    except ConfigError as exc:
        raise TrajectoryError(str(exc)) from exc
    entries = raw.get("trajectories")
    if not isinstance(entries, Mapping):
        raise TrajectoryError(f"{path}: missing mapping 'trajectories'")
    return dict(entries)


def load_trajectory(
    name: str, *, omega: float | None = None, config: Mapping[str, Any] | None = None
) -> Trajectory:
    """Build one of the spec's trajectories by name (:data:`TRAJECTORY_NAMES`).

    Args:
        name: ``tracking`` (default of the controller), ``validation``, ``cross_validation``,
            ``excitation``.
        omega: for the sinusoids with one common frequency (``tracking``, ``cross_validation``):
            that frequency [rad/s], any positive value (the published ones are listed in the
            config as ``omega_choices``; whether the console can run it is for the limit check).
            ``None``: the config's value.
        config: the ``trajectories`` mapping (default: :func:`load_trajectory_config`).

    Raises:
        TrajectoryError: unknown name, a bad ``omega``, or a malformed config entry.
    """
    entries = config if config is not None else load_trajectory_config()
    if name not in entries:
        raise TrajectoryError(
            f"unknown trajectory {name!r}: use one of {', '.join(sorted(entries))}"
        )
    entry = entries[name]
    where = f"trajectories.yaml: {name}"
    try:
        kind = entry.get("kind") if isinstance(entry, Mapping) else None
        if kind == "sinusoid":
            omegas = vector(entry, "omega", where)
            if omega is not None:
                if (
                    isinstance(omega, bool)
                    or not isinstance(omega, (int, float))
                    or not (math.isfinite(omega) and omega > 0)
                ):
                    raise TrajectoryError(
                        f"trajectory {name}: omega must be a positive number, got {omega!r}"
                    )
                if np.ptp(omegas) != 0.0:
                    raise TrajectoryError(
                        f"trajectory {name} has per-joint frequencies {omegas.tolist()}: omega cannot be overridden"
                    )
                omegas = np.full(3, float(omega))
            duration = (
                number(entry, "duration", where, positive=True)
                if "duration" in entry
                else math.inf
            )
            return Sinusoid(
                amplitude=vector(entry, "amplitude", where),
                omega=omegas,
                phase=vector(entry, "phase", where),
                offset=vector(entry, "offset", where),
                duration=duration,
                name=name,
            )
        if kind == "fourier":
            if omega is not None:
                raise TrajectoryError(
                    f"trajectory {name} is a Fourier series: omega does not apply"
                )
            harmonics = int(number(entry, "harmonics", where, positive=True))
            coefficients = []
            for key in ("a", "b"):
                rows = entry.get(key)
                if not isinstance(rows, Mapping) or set(rows) != set(JOINT_NAMES):
                    raise TrajectoryError(
                        f"{where}: '{key}' must map each of {list(JOINT_NAMES)} to {harmonics} numbers"
                    )
                coefficients.append(
                    [vector(rows, joint, f"{where}: {key}", harmonics) for joint in JOINT_NAMES]
                )
            return FourierSeries(
                a=coefficients[0],
                b=coefficients[1],
                q0=vector(entry, "q0", where),
                period=number(entry, "period", where, positive=True),
                name=name,
            )
    except ConfigError as exc:
        raise TrajectoryError(str(exc)) from exc
    raise TrajectoryError(
        f"{where}: unknown kind {entry.get('kind') if isinstance(entry, Mapping) else entry!r}"
    )
