"""The retina contact in closed loop, lock-step: the harness of issue 24's stability verdict and
of the contact benchmark (``eye_benchmark --contact``). No rclpy.

The emulated console (the native emulator's physics and board, in a thread of this process) and
the driver's real-time core (its thread, real UDP on loopback, the in-core controller
compensating gravity, the eye rendered in the core) answer each other STATE by STATE. The
emulated hand (the emulator's own spring-damper at the tip, ``HAND_STIFFNESS``,
``HAND_DAMPING``) plays a table of tip targets: a minimum-jerk approach from the resting tip and
a hold. Everything here is counts and the emulator's truth, never wall-clock timing, so the
figures are the same on any machine.

The plant has no Coulomb friction and no elasticity (its viscous loss stays): a friction dead
band would let the equilibrium lie anywhere inside it, and the verdict is the contact's.

Figures of a settled contact (:func:`contact_figures`, docs/eye.md "Stability"): the force the
hand feels (the truth log) against ``force_gain k delta`` (``delta`` the true penetration from
the truth joints by the Python model), its spread, and its spectrum above the hand's band
``HAND_BAND_HZ``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from arash_driver import _native
from arash_driver.eye_settings import eye_settings
from arash_driver.native_model import native_model
from arash_driver.plant import PlantOptions, native_plant
from arash_driver.settings import DriverSettings, core_config
from arash_dynamics.config import ConsoleConfig
from arash_dynamics.eye_config import EyeConfig, Fixtures
from arash_dynamics.model import ConsoleModel

from ..control.controller import InCoreController
from ..training.hands import initial_pose, minimum_jerk

#: The emulated hand at the tip [N/m, N s/m] (config/hands.yaml's order of stiffness).
HAND_STIFFNESS, HAND_DAMPING = 300.0, 3.0
#: The table: approach [s], hold [s]; the last SETTLED_S [s] of it are the settled contact.
APPROACH_S, HOLD_S, SETTLED_S = 1.0, 1.5, 0.5
PERIOD = 0.001  #: s, one STATE per tick
#: Hz. The hand's band: what a hand puts in lies below it (voluntary motion below about 10 Hz,
#: physiological tremor 8-12 Hz: tasks.yaml's tremor band; the emulated hand's table is a
#: minimum-jerk path, below 5 Hz). A contact's chatter is what lies above it (the unstable
#: contact at twice the gain without the prediction limit-cycles at 66 Hz).
HAND_BAND_HZ = 20.0
#: Beyond the retina [m] along the insertion direction: the hand's target of the push.
PUSH_DEPTH = 0.002


class LockstepError(RuntimeError):
    """The lock-step run could not be made (the core never enabled, a tick timed out)."""


def hand_table(model: ConsoleModel, target: np.ndarray, hold: float = HOLD_S) -> np.ndarray:
    """The hand's tip targets [m] (n, 3) every ``PERIOD``: minimum jerk from the resting tip
    (the emulator's initial pose) to ``target`` in ``APPROACH_S``, held ``hold`` [s]."""
    start = model.tip_position(initial_pose())
    t = np.arange(int((APPROACH_S + hold) / PERIOD)) * PERIOD
    s = minimum_jerk(t / APPROACH_S)[:, None]
    return np.ascontiguousarray(start + s * (np.asarray(target, float) - start))


#: Sample records per take_samples call: the binding allocates (and zeroes) room for as many as
#: asked on every call, and a lock-step wait returns a few dozen, so a small batch, repeated
#: while it comes back full, takes the same records without megabytes cleared per call.
SAMPLE_BATCH = 256
#: s between two drains of the rings while a run goes (the core posts a wake-up per sample; the
#: rings hold 65 536 records, seconds of lock-step ticks).
POLL_S = 0.005


def _take_samples(core: Any, ring: int, batches: list, timeout_s: float) -> None:
    """Append to ``batches`` what the core's sample ring ``ring`` holds (waiting up to
    ``timeout_s`` for the first record), in batches of :data:`SAMPLE_BATCH`."""
    batch = core.take_samples(ring, SAMPLE_BATCH, timeout_s)
    batches.append(batch)
    while len(batch) == SAMPLE_BATCH:
        batch = core.take_samples(ring, SAMPLE_BATCH, 0.0)
        batches.append(batch)


def run_lockstep(
    settings: Any, table: np.ndarray, model: ConsoleModel, viscous_scale: float = 1.0
) -> dict[str, Any]:
    """One lock-step run: the core (gravity mode by ``model``, the eye when ``settings`` is a
    native ``EyeSettings``, none when ``None``) against the emulator whose hand plays ``table``
    (the d axis' viscous loss times ``viscous_scale``: a console that is not its model).

    Returns the truth rows of the table's ticks, from the one the amplifiers came on (``q``
    [rad, rad, m], ``hand_force`` [N]: the same ticks whatever the enable hand-shake took, so
    the same figures every run) and the core's sample records (``eye_rendered``, ``rendered_force`` [N]), the core's
    ``stats`` and the ``last_batch`` of samples.

    Raises:
        LockstepError: the core did not activate or enable, a lock-step tick timed out, or the
            run ended before the table did.
    """
    ticks = table.shape[0] + 1000  # the enable hand-shake and slack
    console = ConsoleConfig.load()  # once for the plant, the driver's settings and the controller
    options = _native.emulator.EmulatorOptions()
    options.port = 0
    options.lockstep = True
    options.max_ticks = ticks
    options.truth_rows = True
    options.hold_until_enabled = True
    options.set_hand(HAND_STIFFNESS, HAND_DAMPING, table, PERIOD, 0, 0.0)
    plant = native_plant(
        PlantOptions(
            coulomb=False,
            elasticity=False,
            truth_params="identified",
            viscous_scale=(1.0, 1.0, viscous_scale),
        ),
        initial_pose=initial_pose(),
        model=model,
        console=console,
    )
    emulator = _native.emulator.Emulator(options, plant)
    port = emulator.bind()
    driver = DriverSettings.from_parameters(
        {
            "board_port": port,
            "lockstep": True,
            "core_priority": 0,
            "lock_memory": False,
            "link_timeout": 5.0,
        },
        console=console,
    )
    controller = InCoreController(
        send=lambda *_: (True, ""),
        follow=lambda *_: True,
        model=model,
        mode="gravity",
        friction_feedforward=False,
        console=console,
    )
    core = _native.Core(core_config(driver, console=console), *controller.core_arguments())
    if settings is not None:
        core.set_renderer(native_model(model), settings)
    ring = core.add_sample_consumer(1 << 16)
    core.start()
    emulator.start()
    kind = _native.RequestKind
    truth, batches = [], []
    try:
        if not core.call(kind.ACTIVATE, b"", 5.0)[0]:
            raise LockstepError("the core did not activate")
        deadline = time.monotonic() + 30.0  # a guard against a hang, not a figure
        while not core.call(kind.ENABLE, b"", 5.0)[0]:
            if time.monotonic() > deadline:
                raise LockstepError("the core never enabled")
            time.sleep(0.01)
        deadline = time.monotonic() + 600.0  # lock-step: as long as the machine needs
        while not emulator.finished:
            if time.monotonic() > deadline:
                raise LockstepError("the lock-step run did not finish in 600 s")
            truth += emulator.pop_truth(4096)
            _take_samples(core, ring, batches, 0.05)
            time.sleep(POLL_S)  # let records gather: one wake-up per few dozen ticks, not each
        emulator.join()
        truth += emulator.pop_truth(1 << 16)
    finally:
        emulator.request_stop()
        emulator.join()
        core.stop()
    _take_samples(core, ring, batches, 0.0)
    rows = np.array(truth, dtype=float)
    enabled = rows[:, 20].astype(int) & 1 != 0  # STATUS_ENABLED
    first = int(np.argmax(enabled))
    if not enabled.any() or rows.shape[0] - first < table.shape[0]:
        raise LockstepError(
            f"the run ended {table.shape[0] - (rows.shape[0] - first)} ticks early"
        )
    rows = rows[first : first + table.shape[0]]
    timeouts = emulator.stats()["lockstep_timeouts"], core.stats()["lockstep_timeouts"]
    if timeouts != (0, 0):
        raise LockstepError(f"lock-step timeouts (emulator, core): {timeouts}")
    samples = [b for b in batches if len(b)]
    return {
        "q": rows[:, 3:6],
        "hand_force": rows[:, 23:26],
        "eye_rendered": np.concatenate([b.eye_rendered for b in samples]),
        "rendered_force": np.concatenate([b.rendered_force for b in samples]),
        "stats": core.stats(),
        "last_batch": samples[-1],
    }


def penetration(model: ConsoleModel, eye: EyeConfig, q: np.ndarray) -> np.ndarray:
    """The true penetration [m] of each row's tip (Python model; the push stays over the
    retina's cap, so ``max(0, r - R)``)."""
    tips = np.array([model.tip_position(row) for row in q])
    r = np.linalg.norm(tips - eye.centre, axis=1)
    return np.maximum(0.0, r - eye.radius)


def retina_target(eye: EyeConfig) -> np.ndarray:
    """``PUSH_DEPTH`` beyond the retina along the insertion direction (the posterior wall,
    over the retina's cap): the hand's target [m]."""
    return eye.centre + (eye.radius + PUSH_DEPTH) * eye.insertion_direction


def amplitude_spectrum(signal: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of ``signal`` sampled every ``period`` [s]:
    ``(frequency [Hz], amplitude [signal's unit])``, a sinusoid of amplitude ``a`` on a bin
    reading ``a``. Its linear trend removed first (the hand's slow settling is not chatter),
    a Hann window (coherent gain corrected)."""
    x = np.asarray(signal, float)
    t = np.arange(x.size)
    x = x - np.polyval(np.polyfit(t, x, 1), t)
    window = np.hanning(x.size)
    amplitude = 2.0 * np.abs(np.fft.rfft(x * window)) / window.sum()
    return np.fft.rfftfreq(x.size, period), amplitude


@dataclass(frozen=True)
class ContactFigures:
    """A settled retina contact's figures (the last ``SETTLED_S`` of the hold)."""

    gain_factor: float  #: force_gain over eye.yaml's [-]
    viscous_scale: float  #: the d axis' viscous loss over the identified one [-]
    prediction_horizon: float  #: [s]
    stiffness: float  #: force_gain k [N/m] at the tip
    static_force: float  #: mean force the hand feels [N]
    force_error: float  #: max |felt - K delta| / (K delta) [-]
    spread: float  #: peak-to-peak of the felt force over its mean [-]
    peak_amplitude: float  #: largest amplitude of the felt force above HAND_BAND_HZ [N]
    peak_frequency: float  #: where [Hz]
    peak_fraction: float  #: peak_amplitude / static_force [-]
    penetration_peak: float  #: largest amplitude of the true penetration above the band [m]
    max_penetration: float  #: over the whole run [m]
    penetration_bound: float  #: the hand's bound K_h PUSH_DEPTH / K [m]
    settled_penetration: float  #: mean over the settled window [m]


def contact_figures(
    out: dict[str, Any],
    model: ConsoleModel,
    eye: EyeConfig,
    gain_factor: float = 1.0,
    viscous_scale: float = 1.0,
) -> ContactFigures:
    """The figures of a settled push (``out`` from :func:`run_lockstep` with ``eye`` rendered,
    the hand's table from :func:`retina_target`)."""
    stiffness = eye.force_gain * eye.retina_stiffness
    settled = slice(-int(SETTLED_S / PERIOD), None)
    delta = penetration(model, eye, out["q"])
    felt = np.linalg.norm(out["hand_force"], axis=1)  # the hand pushes as hard as pushed back
    expected = stiffness * delta[settled]
    static = float(felt[settled].mean())
    frequency, amplitude = amplitude_spectrum(felt[settled], PERIOD)
    above = frequency > HAND_BAND_HZ
    peak = int(np.argmax(np.where(above, amplitude, -1.0)))
    _, depth_amplitude = amplitude_spectrum(delta[settled], PERIOD)
    return ContactFigures(
        gain_factor=gain_factor,
        viscous_scale=viscous_scale,
        prediction_horizon=eye.prediction_horizon,
        stiffness=stiffness,
        static_force=static,
        # (a contact that left the retina reads as a huge error, not a division by zero)
        force_error=float(np.max(np.abs(felt[settled] - expected) / np.maximum(expected, 1e-12))),
        spread=float(np.ptp(felt[settled]) / static),
        peak_amplitude=float(amplitude[peak]),
        peak_frequency=float(frequency[peak]),
        peak_fraction=float(amplitude[peak] / static),
        penetration_peak=float(depth_amplitude[above].max()),
        max_penetration=float(delta.max()),
        penetration_bound=HAND_STIFFNESS * PUSH_DEPTH / stiffness,
        settled_penetration=float(delta[settled].mean()),
    )


def retina_push(
    gain_factor: float = 1.0,
    prediction_horizon: float | None = None,
    *,
    model: ConsoleModel,
    eye: EyeConfig,
    viscous_scale: float = 1.0,
) -> tuple[ContactFigures, dict[str, Any], EyeConfig]:
    """The hand pushed ``PUSH_DEPTH`` beyond the retina with the eye rendered at ``gain_factor``
    x eye.yaml's force_gain (and ``prediction_horizon`` [s] instead of eye.yaml's when given),
    the lens fixture on, the plant's d-axis viscous loss times ``viscous_scale``:
    ``(figures, the run, the eye rendered)``.

    Raises:
        LockstepError: the run could not be made.
        EyeConfigError: the core refuses the settings.
    """
    rendered = replace(eye, force_gain=eye.force_gain * gain_factor)
    if prediction_horizon is not None:
        rendered = replace(rendered, prediction_horizon=prediction_horizon)
    settings = eye_settings(rendered, Fixtures(lens=True, no_fly=False))
    out = run_lockstep(settings, hand_table(model, retina_target(eye)), model, viscous_scale)
    figures = contact_figures(out, model, rendered, gain_factor, viscous_scale)
    return figures, out, rendered
