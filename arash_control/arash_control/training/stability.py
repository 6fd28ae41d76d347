"""Linearised discrete-time model of two coupled consoles: spectral radius and delay margin. No rclpy.

The model (docs/training.md, section stability) is the coupling law of
:mod:`arash_control.training.coupling` linearised at a pose, with everything between the two
consoles' sensors and actuators that the 1 kHz path has:

* each console a rigid body ``M(q0) xdd = -D xd - K_e x + u + hand`` at the pose ``q0`` (the
  emulator's truth; ``D`` its viscous friction ``Fv``, ``K_e`` its cable elasticity, both from
  ``joint_losses``); Coulomb friction is left out (it only dissipates); gravity is taken as
  compensated exactly (the same model in plant and controller) unless ``gravity_mismatch`` adds
  the gradients of the truth's and the controller model's gravity;
* an optional hand per console: a spring-damper ``K_h, B_h`` [N/m, N s/m] in tip space to a fixed
  target, ``J^T K_h J``, ``J^T B_h J`` in joint space (acting continuously, as a hand does);
* sensing at the tick: the position sample ``y[k] = x(t_k)`` (quantisation left out) and the
  driver's velocity observer (the alpha-beta filter of ``config/driver.yaml``,
  :mod:`arash_driver.velocity`) whose estimate ``v_hat[k]`` is what the controller uses;
* the law: ``u[k] = w_i (K (y_j[k-n] - y_i[k]) + B (v_hat_j[k-n] - v_hat_i[k]))
  + f_v Fv v_v[k] + f_e K_e y_i[k]`` with ``v_v`` the virtual instrument's velocity from the
  own and the peer's estimates (the Coulomb smooth sign linearised only on request), the clip
  left out (the linear region);
* the board's timing: ``u[k]`` is in force during the tick after the sample (one tick of
  computation delay, zero-order hold), and the peer's sample reaches the controller ``n`` ticks
  late (``n`` extra ticks of transport: about 1 in one process, a few over DDS).

The state is both consoles' ``(x, xd)``, their filters' ``(x_f, v_f)``, the effort in force and the
last ``n`` samples each has sent; the one-tick map ``s[k+1] = A s[k]`` is built by pushing the
identity through the same step that :func:`simulate` runs on a vector. With free consoles and the
elasticity fully compensated any common shift of both consoles is an equilibrium (nothing holds
the pair anywhere): :func:`spectral_radius` removes that invariant subspace (eigenvalue exactly 1,
``A s = s``) and returns the largest ``|lambda|`` of what is left; everything else, a neutral
velocity mode included, counts.

:func:`simulate_pair` is the nonlinear check beside it: two emulator plants
(the emulator's native plant, :func:`arash_driver.plant.native_plant`) coupled through the oracle
with the same timing.

``python -m arash_control.training.stability`` prints the table of docs/training.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from arash_dynamics.config import ConfigError, check_number, config_dir, load_yaml, vector
from arash_dynamics.model import ConsoleModel, joint_vector

from .coupling import CouplingConfig, CouplingError, check_authority

#: The authorities and extra transport delays [ticks] of the printed table.
TABLE_AUTHORITIES: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
TABLE_DELAYS: tuple[int, ...] = (0, 1, 2, 3, 5, 10, 20)


class StabilityError(ValueError):
    """A bad argument of the stability model (delay, pose, hand, filter); says which."""


@dataclass(frozen=True)
class Hand:
    """An operator's hand: a spring-damper from the console to a target.

    Attributes:
        stiffness: ``K_h``: in tip space a scalar [N/m] (the same on the three tip axes), in joint
            space 3 numbers [N m/rad, N m/rad, N/m]; >= 0.
        damping: ``B_h``: [N s/m], or in joint space [N m s/rad, N m s/rad, N s/m]; >= 0.
        space: ``"tip"`` (mapped through the tip Jacobian: ``J^T K_h J``) or ``"joint"``.
    """

    stiffness: float | tuple[float, float, float]
    damping: float | tuple[float, float, float]
    space: str = "tip"

    def __post_init__(self) -> None:
        if self.space not in ("tip", "joint"):
            raise StabilityError(f"Hand.space must be 'tip' or 'joint', got {self.space!r}")
        for name in ("stiffness", "damping"):
            value = getattr(self, name)
            if self.space == "tip":
                check_number(value, f"Hand.{name}", nonnegative=True, error=StabilityError)
            else:
                from arash_dynamics.config import check_vector

                check_vector(value, f"Hand.{name}", nonnegative=True, error=StabilityError)

    def joint_matrices(self, model: ConsoleModel, q) -> tuple[np.ndarray, np.ndarray]:
        """``(K, B)`` in joint space at ``q`` (3, 3)."""
        if self.space == "joint":
            return np.diag(np.asarray(self.stiffness, float)), np.diag(
                np.asarray(self.damping, float)
            )
        jac = model.jacobian(q)[:3]
        return float(self.stiffness) * jac.T @ jac, float(self.damping) * jac.T @ jac


@dataclass(frozen=True)
class FilterGains:
    """The driver's alpha-beta velocity observer at its nominal period (``config/driver.yaml``).

    Attributes:
        alpha, beta: per-joint gains (3,) of ``x = x_pred + alpha e``, ``v += beta / T e``.
    """

    alpha: np.ndarray
    beta: np.ndarray

    @classmethod
    def from_design(cls, frequency, damping: float, period: float) -> "FilterGains":
        """Both poles at ``exp(s T)`` of ``s^2 + 2 zeta w s + w^2``, ``w = 2 pi frequency`` [Hz]
        (the observer's design, docs/driver.md): ``alpha = 1 - p1 p2``, ``beta = (1 - p1)(1 - p2)``.

        Raises:
            StabilityError: a non-positive frequency, damping or period.
        """
        f = np.broadcast_to(np.asarray(frequency, dtype=float), (3,))
        if not (np.all(np.isfinite(f)) and np.all(f > 0) and damping > 0 and period > 0):
            raise StabilityError(
                f"velocity filter needs frequency > 0, damping > 0, period > 0; got "
                f"{f.tolist()}, {damping!r}, {period!r}"
            )
        poles = np.roots([1.0, 2.0 * damping, 1.0])  # of s/w
        z = np.exp(np.outer(2.0 * math.pi * f * period, poles))  # (3, 2) complex
        alpha = np.real(1.0 - z[:, 0] * z[:, 1])
        beta = np.real((1.0 - z[:, 0]) * (1.0 - z[:, 1]))
        return cls(alpha=alpha, beta=beta)

    @classmethod
    def from_driver_config(cls, period: float = 0.001) -> "FilterGains":
        """The filter of ``config/driver.yaml`` (``velocity_filter_frequency``, ``_damping``).

        Raises:
            ConfigError: the driver's configuration is missing or malformed.
        """
        from arash_driver.settings import default_parameters

        params = default_parameters()
        return cls.from_design(
            params["velocity_filter_frequency"], float(params["velocity_filter_damping"]), period
        )


@dataclass(frozen=True)
class Options:
    """What the linear model includes beyond the law (defaults: the configured console).

    Attributes:
        period: the tick [s].
        feedforward: the coupling's joint-loss feed-forward (viscous on ``v_v``, elasticity).
        coulomb_slope: linearise the feed-forward's ``f_c Fc tanh(v / v_eps)`` at ``v = 0`` (its
            steepest slope, ``f_c Fc / v_eps``) instead of leaving it out.
        gravity_mismatch: add the truth's gravity gradient to the plant and the controller
            model's (delayed) to the law: the emulator's ``identified`` truth against ``cad``.
        stiffness_scale, damping_scale: factors on the configured ``K``, ``B`` (what-ifs).
        plant_viscous_scale: factor on the plant's viscous friction (what the physical damping
            contributes; the feed-forward keeps the controller model's).
    """

    period: float = 0.001
    feedforward: bool = True
    coulomb_slope: bool = False
    gravity_mismatch: bool = False
    stiffness_scale: float = 1.0
    damping_scale: float = 1.0
    plant_viscous_scale: float = 1.0


@dataclass
class LinearConsole:
    """One console's linear plant at the pose (continuous time; joint space, SI units).

    Attributes:
        mass: ``M(q0)`` (3, 3).
        damping: viscous friction plus the hand's damping (3, 3) [N m s/rad ...].
        stiffness: elasticity, the hand's stiffness and, with ``gravity_mismatch``, the truth's
            gravity gradient (3, 3).
        law_stiffness: what the law adds on the measured position besides the coupling: the
            elasticity feed-forward minus the controller model's gravity gradient (3, 3).
        viscous_ff: ``f_v Fv`` (+ the linearised Coulomb slope) on ``v_v`` (3,).
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    law_stiffness: np.ndarray
    viscous_ff: np.ndarray


@dataclass
class CoupledSystem:
    """The one-tick map ``s[k+1] = A s[k]`` and its state layout.

    Attributes:
        A: (N, N).
        delay: the extra transport delay ``n`` [ticks].
        authority: ``a``.
        slices: name -> slice of the state (``x0, v0, xf0, vf0, u0, y0, vh0`` and the same with
            1 for the trainee; ``y``/``vh`` hold the last ``n`` samples sent, newest first).
        consoles: the two :class:`LinearConsole` (trainer, trainee).
        phi, gamma: each console's zero-order-hold discretisation over one tick (6x6, 6x3).
    """

    A: np.ndarray
    delay: int
    authority: float
    slices: dict[str, slice]
    consoles: tuple[LinearConsole, LinearConsole]
    phi: tuple[np.ndarray, np.ndarray]
    gamma: tuple[np.ndarray, np.ndarray]
    config: CouplingConfig = field(repr=False)
    filter: FilterGains = field(repr=False)
    options: Options = field(repr=False)

    @property
    def size(self) -> int:
        return self.A.shape[0]


def _expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring of a Taylor series (small, well-scaled matrices)."""
    norm = np.linalg.norm(matrix, 1)
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    scaled = matrix / (2.0**squarings)
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def zero_order_hold(console: LinearConsole, period: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of ``z = (x, xd)`` over one tick with the effort held (exact ZOH)."""
    minv = np.linalg.inv(console.mass)
    f = np.zeros((9, 9))
    f[0:3, 3:6] = np.eye(3)
    f[3:6, 0:3] = -minv @ console.stiffness
    f[3:6, 3:6] = -minv @ console.damping
    f[3:6, 6:9] = minv
    e = _expm(f * period)
    return e[0:6, 0:6], e[0:6, 6:9]


def hand_from_config(role: str, raw_hands=None) -> Hand | None:
    """The ``hands.<role>`` impedance of ``config/training.yaml`` if it names one
    (``stiffness`` [N/m] and ``damping`` [N s/m], scalars), else None.

    Raises:
        ConfigError: the entry exists but its stiffness or damping is malformed.
    """
    if raw_hands is None:
        raw_hands = load_yaml(config_dir() / "training.yaml").get("hands") or {}
    entry = raw_hands.get(role) if isinstance(raw_hands, dict) else None
    if not isinstance(entry, dict) or "stiffness" not in entry or "damping" not in entry:
        return None
    where = f"training.yaml: hands: {role}"
    return Hand(
        stiffness=check_number(
            entry["stiffness"], f"{where}: field 'stiffness'", nonnegative=True
        ),
        damping=check_number(entry["damping"], f"{where}: field 'damping'", nonnegative=True),
    )


def linear_console(
    config: CouplingConfig,
    pose,
    hand: Hand | None,
    options: Options,
    *,
    truth: ConsoleModel,
    model: ConsoleModel,
) -> LinearConsole:
    """One console's :class:`LinearConsole` at ``pose`` [rad, rad, m].

    Raises:
        StabilityError: a malformed pose.
    """
    try:
        q0 = joint_vector(pose, "pose")
    except ValueError as exc:
        raise StabilityError(str(exc)) from exc
    losses = truth.joint_losses
    mass = truth.mass_matrix(q0)
    damping = np.diag(losses.viscous * options.plant_viscous_scale)
    stiffness = np.diag(losses.elasticity)
    if hand is not None:
        hand_k, hand_b = hand.joint_matrices(truth, q0)
        damping = damping + hand_b
        stiffness = stiffness + hand_k
    law_stiffness = np.zeros((3, 3))
    viscous_ff = np.zeros(3)
    ff = config.feedforward
    if options.feedforward:
        ctl = model.joint_losses
        law_stiffness = law_stiffness + np.diag(ff.elasticity * ctl.elasticity)
        viscous_ff = ff.viscous * ctl.viscous
        if options.coulomb_slope:
            viscous_ff = viscous_ff + ff.coulomb * ctl.coulomb / ff.velocity_epsilon
    if options.gravity_mismatch:
        stiffness = stiffness + gravity_gradient(truth, q0)
        law_stiffness = law_stiffness + gravity_gradient(model, q0)
    return LinearConsole(mass, damping, stiffness, law_stiffness, viscous_ff)


def gravity_gradient(model: ConsoleModel, q0: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """``d g / d q`` at ``q0`` (3, 3) by central differences [N m/rad, ... N/m]."""
    out = np.empty((3, 3))
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = step
        out[:, k] = (model.gravity(q0 + dq) - model.gravity(q0 - dq)) / (2.0 * step)
    return out


def _layout(delay: int) -> dict[str, slice]:
    slices: dict[str, slice] = {}
    start = 0
    for c in (0, 1):
        for name, size in (("x", 3), ("v", 3), ("xf", 3), ("vf", 3), ("u", 3)):
            slices[f"{name}{c}"] = slice(start, start + size)
            start += size
        for name in ("y", "vh"):
            slices[f"{name}{c}"] = slice(start, start + 3 * delay)
            start += 3 * delay
    slices["all"] = slice(0, start)
    return slices


def coupled_system(
    config: CouplingConfig | None = None,
    authority: float = 1.0,
    delay: int = 0,
    *,
    pose=None,
    hands: tuple[Hand | None, Hand | None] = (None, None),
    options: Options = Options(),
    filter_gains: FilterGains | None = None,
    truth: ConsoleModel | None = None,
    model: ConsoleModel | None = None,
) -> CoupledSystem:
    """Build the one-tick map of the two coupled consoles (module docstring).

    Args:
        config: the coupling (default ``CouplingConfig.load()``).
        authority: ``a`` in [0, 1].
        delay: extra ticks ``n`` >= 0 of transport delay of the peer state.
        pose: the linearisation pose [rad, rad, m] of both consoles (default the emulator's
            initial pose of ``config/console.yaml``).
        hands: (trainer's, trainee's) :class:`Hand` or None (free).
        options: :class:`Options`.
        filter_gains: the velocity observer (default: ``config/driver.yaml``'s).
        truth: the plant's rigid-body truth (default ``identified``, the emulator's).
        model: the controller's model (default ``cad``).

    Raises:
        StabilityError: a negative or non-integer delay, a malformed pose.
        CouplingError: an authority outside [0, 1].
        ConfigError: malformed configuration.
    """
    from arash_dynamics.config import ConsoleConfig

    a = check_authority(authority)
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
        raise StabilityError(f"delay must be an integer number of ticks >= 0, got {delay!r}")
    delay = int(delay)
    config = config if config is not None else CouplingConfig.load()
    if options.stiffness_scale != 1.0 or options.damping_scale != 1.0:
        config = replace(
            config,
            stiffness=config.stiffness * options.stiffness_scale,
            damping=config.damping * options.damping_scale,
        )
    if pose is None:
        pose = vector(ConsoleConfig.load().emulator, "initial_pose", "console.yaml: emulator")
    truth = truth if truth is not None else ConsoleModel.load("identified")
    model = model if model is not None else ConsoleModel.load("cad")
    gains = (
        filter_gains
        if filter_gains is not None
        else FilterGains.from_driver_config(options.period)
    )
    consoles = tuple(
        linear_console(config, pose, hand, options, truth=truth, model=model) for hand in hands
    )
    holds = tuple(zero_order_hold(c, options.period) for c in consoles)
    slices = _layout(delay)
    system = CoupledSystem(
        A=np.zeros((0, 0)),
        delay=delay,
        authority=a,
        slices=slices,
        consoles=consoles,  # type: ignore[arg-type]
        phi=(holds[0][0], holds[1][0]),
        gamma=(holds[0][1], holds[1][1]),
        config=config,
        filter=gains,
        options=options,
    )
    n = slices["all"].stop
    system.A = step(system, np.eye(n))
    return system


def step(system: CoupledSystem, state: np.ndarray) -> np.ndarray:
    """One tick of the linear model on ``state`` (N,) or a batch of columns (N, m).

    Order within tick ``k``: sample ``y = x(t_k)``, filter update, the law from the own sample
    and the peer's sample ``n`` ticks old, the plant over the tick with the effort computed at
    ``k - 1``, then the new effort and samples are stored.
    """
    s, config, gains, period = system.slices, system.config, system.filter, system.options.period
    a, n = system.authority, system.delay
    state = np.asarray(state, dtype=float)
    single = state.ndim == 1
    cols = state.reshape(state.shape[0], -1)
    out = np.zeros_like(cols)
    y, vh = [], []
    for c in (0, 1):
        x, xf, vf = cols[s[f"x{c}"]], cols[s[f"xf{c}"]], cols[s[f"vf{c}"]]
        predicted = xf + period * vf
        error = x - predicted
        out[s[f"xf{c}"]] = predicted + gains.alpha[:, None] * error
        out[s[f"vf{c}"]] = vf + (gains.beta / period)[:, None] * error
        y.append(x)
        vh.append(out[s[f"vf{c}"]])
    for c in (0, 1):
        p = 1 - c
        if n == 0:
            y_peer, vh_peer = y[p], vh[p]
        else:
            y_peer = cols[s[f"y{p}"]][3 * (n - 1) : 3 * n]
            vh_peer = cols[s[f"vh{p}"]][3 * (n - 1) : 3 * n]
        w = 1.0 - a if c == 0 else a
        own = a if c == 0 else 1.0 - a
        console = system.consoles[c]
        v_virtual = own * vh[c] + (1.0 - own) * vh_peer
        u_new = (
            w * (config.stiffness[:, None] * (y_peer - y[c]))
            + w * (config.damping[:, None] * (vh_peer - vh[c]))
            + console.viscous_ff[:, None] * v_virtual
            + console.law_stiffness @ y[c]
        )
        z = np.vstack([cols[s[f"x{c}"]], cols[s[f"v{c}"]]])
        z_next = system.phi[c] @ z + system.gamma[c] @ cols[s[f"u{c}"]]
        out[s[f"x{c}"]] = z_next[0:3]
        out[s[f"v{c}"]] = z_next[3:6]
        out[s[f"u{c}"]] = u_new
    for c in (0, 1):
        if n > 0:
            out[s[f"y{c}"]] = np.vstack([y[c], cols[s[f"y{c}"]][: 3 * (n - 1)]])
            out[s[f"vh{c}"]] = np.vstack([vh[c], cols[s[f"vh{c}"]][: 3 * (n - 1)]])
    return out[:, 0] if single else out


def equilibrium_subspace(system: CoupledSystem, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (N, d) of ``{s : A s = s}`` (d = 0 when no state is an equilibrium
    besides 0): with free consoles, the common shift of both (d = 3)."""
    n = system.size
    _u, sigma, vt = np.linalg.svd(system.A - np.eye(n))
    scale = max(1.0, float(np.linalg.norm(system.A, 2)))
    return vt[sigma <= tol * scale].T


def eigenvalues(system: CoupledSystem) -> np.ndarray:
    """Eigenvalues of ``A`` on the quotient by :func:`equilibrium_subspace` (sorted by |lambda|,
    largest first): the modes that decay, or grow, from any disagreement or motion."""
    basis = equilibrium_subspace(system)
    a = system.A
    if basis.shape[1]:
        # Complete the basis; A is block upper-triangular in it (A S = S).
        q, _r = np.linalg.qr(np.hstack([basis, np.eye(a.shape[0])]))
        perp = q[:, basis.shape[1] : a.shape[0]]
        a = perp.T @ a @ perp
    values = np.linalg.eigvals(a)
    return values[np.argsort(-np.abs(values))]


def spectral_radius(*args, **kwargs) -> float:
    """Largest ``|lambda|`` of :func:`eigenvalues` of ``coupled_system(*args, **kwargs)`` (< 1:
    every disagreement and motion decays; the rate per tick is ``-ln(rho)``).

    Raises:
        as :func:`coupled_system`.
    """
    system = kwargs.pop("system", None) or coupled_system(*args, **kwargs)
    return float(np.abs(eigenvalues(system)[0]))


def _load_defaults_once(kwargs: dict) -> None:
    """What :func:`coupled_system` would read from ``config/`` for every system (the models, the
    driver's filter gains, the emulator's pose), put into ``kwargs`` once for a series."""
    from arash_dynamics.config import ConsoleConfig

    kwargs.setdefault("truth", ConsoleModel.load("identified"))
    kwargs.setdefault("model", ConsoleModel.load("cad"))
    if kwargs.get("filter_gains") is None:
        period = kwargs.get("options", Options()).period
        kwargs["filter_gains"] = FilterGains.from_driver_config(period)
    if kwargs.get("pose") is None:
        kwargs["pose"] = vector(
            ConsoleConfig.load().emulator, "initial_pose", "console.yaml: emulator"
        )


def max_stable_delay(
    config: CouplingConfig | None = None,
    authority: float = 1.0,
    *,
    max_delay: int = 60,
    **kwargs,
) -> int:
    """The largest extra delay ``n`` [ticks] such that every delay ``0..n`` is stable (spectral
    radius < 1); -1 when even ``n = 0`` is not, ``max_delay`` when all up to it are.

    Raises:
        as :func:`coupled_system`.
    """
    config = config if config is not None else CouplingConfig.load()
    _load_defaults_once(kwargs)
    for n in range(max_delay + 1):
        if spectral_radius(config, authority, n, **kwargs) >= 1.0:
            return n - 1
    return max_delay


def table(
    config: CouplingConfig | None = None,
    *,
    authorities: Sequence[float] = TABLE_AUTHORITIES,
    delays: Sequence[int] = TABLE_DELAYS,
    max_delay: int = 60,
    **kwargs,
) -> list[dict]:
    """Rows ``{authority, rho: {delay: value}, max_stable_delay}`` for the printed table."""
    config = config if config is not None else CouplingConfig.load()
    _load_defaults_once(kwargs)
    rows = []
    for a in authorities:
        rho = {n: spectral_radius(config, a, n, **kwargs) for n in delays}
        rows.append(
            {
                "authority": a,
                "rho": rho,
                "max_stable_delay": max_stable_delay(config, a, max_delay=max_delay, **kwargs),
            }
        )
    return rows


def format_table(rows: list[dict], title: str, max_delay: int) -> str:
    """The rows of :func:`table` as a Markdown table."""
    delays = list(rows[0]["rho"])
    head = "| a | " + " | ".join(f"n = {n}" for n in delays) + " | max stable n |"
    lines = [f"{title}", "", head, "|" + "---|" * (len(delays) + 2)]
    for row in rows:
        cells = " | ".join(f"{row['rho'][n]:.5f}" for n in delays)
        margin = row["max_stable_delay"]
        shown = f">= {margin}" if margin >= max_delay else str(margin)
        lines.append(f"| {row['authority']:.2f} | {cells} | {shown} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- nonlinear check
@dataclass(frozen=True)
class PairScenario:
    """A scripted run of two emulated consoles coupled through the oracle (:func:`simulate_pair`).

    The trainer's hand is a joint-space spring-damper to a target that moves
    ``q0 + amplitude (1 - cos(2 pi t / motion_period)) / 2`` for ``motion_time`` (whole periods:
    it starts and stops at rest), then stays at ``q0`` for ``hold_time``; the trainee's hand is a
    passive joint-space spring-damper to where it started.

    Attributes:
        authority: ``a`` at start.
        switch_to, switch_at: ramp ``a`` to ``switch_to`` at ``switch_at`` [s] (None: no switch),
            over the configured ``authority.ramp_time``.
        delay: extra ticks of transport of the peer state (each console sees the other's sample
            ``delay`` ticks late).
        motion_time, motion_period, hold_time: [s].
        amplitude: of the target [rad, rad, m].
        trainer_hand, trainee_hand: :class:`Hand` in joint space.
        controller_model: the consoles' controller model (``cad``, what a console runs by
            default, or ``identified``, the emulator's truth).
        trainee_offset: the trainee console's start pose minus the trainer's [rad, rad, m].
    """

    authority: float = 1.0
    switch_to: float | None = None
    switch_at: float = 0.0
    delay: int = 1
    motion_time: float = 4.0
    motion_period: float = 4.0
    hold_time: float = 2.0
    amplitude: tuple[float, float, float] = (0.35, 0.35, 0.010)
    trainer_hand: Hand = Hand((0.5, 0.5, 150.0), (0.02, 0.02, 4.0), space="joint")
    trainee_hand: Hand = Hand((0.02, 0.02, 5.0), (0.01, 0.01, 1.0), space="joint")
    controller_model: str = "cad"
    trainee_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class PairResult:
    """Per-tick records of :func:`simulate_pair` (index 0: trainer, 1: trainee).

    Attributes:
        time: (N,) [s]; q, qd: (2, N, 3) true state; effort: (2, N, 3) the law's effort
            [N m, N m, N]; authority: (N,); tip_distance: (N,) [m] between the true tips;
        target_stop: when the trainer's target came to rest [s].
    """

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    authority: np.ndarray
    tip_distance: np.ndarray
    target_stop: float


def simulate_pair(
    scenario: PairScenario = PairScenario(),
    config: CouplingConfig | None = None,
    *,
    period: float = 0.001,
) -> PairResult:
    """Two emulated consoles (the emulator's physics, its native plant
    :func:`arash_driver.plant.native_plant`: identified truth, friction, elasticity, end stops,
    counts, DAC) coupled at 1 kHz through
    :func:`~arash_control.training.coupling.coupling_effort`, each with the driver's velocity
    filter, one tick of computation delay (the effort from sample ``k`` is in force during tick
    ``k + 1``) and ``scenario.delay`` ticks of peer transport; the authority through an
    :class:`~arash_control.training.coupling.AuthorityRamp` advanced every tick.

    Raises:
        StabilityError: a negative delay. ConfigError: malformed configuration.
    """
    from arash_driver.plant import PlantOptions, native_plant

    from ..tools.simulate import driver_velocity_filter

    from ..reference.coupling import AuthorityRamp, coupling_effort

    if scenario.delay < 0:
        raise StabilityError(f"delay must be >= 0 ticks, got {scenario.delay!r}")
    config = config if config is not None else CouplingConfig.load()
    model = ConsoleModel.load(scenario.controller_model)
    options = PlantOptions()
    truth = ConsoleModel.load(options.truth_params)
    plants = [native_plant(options, model=truth) for _ in range(2)]
    q0 = plants[0].q
    plants[1].reset(q0 + np.asarray(scenario.trainee_offset, float))
    filters = [driver_velocity_filter(period) for _ in range(2)]
    ramp = AuthorityRamp(scenario.authority, config.ramp_time)
    hands = [scenario.trainer_hand, scenario.trainee_hand]
    hand_k = [np.asarray(h.stiffness, float) for h in hands]
    hand_b = [np.asarray(h.damping, float) for h in hands]
    rest = [plants[0].q, plants[1].q]
    amplitude = np.asarray(scenario.amplitude, float)
    ticks = int(round((scenario.motion_time + scenario.hold_time) / period))
    n = scenario.delay
    history: list[list[tuple[np.ndarray, np.ndarray]]] = [[], []]
    in_force = [np.zeros(3), np.zeros(3)]
    rec_q = np.empty((2, ticks, 3))
    rec_qd = np.empty((2, ticks, 3))
    rec_u = np.empty((2, ticks, 3))
    rec_a = np.empty(ticks)
    tip = np.empty(ticks)
    roles = ("trainer", "trainee")
    switched = scenario.switch_to is None
    for k in range(ticks):
        t = k * period
        if not switched and t >= scenario.switch_at:
            ramp.set_target(scenario.switch_to)  # type: ignore[arg-type]
            switched = True
        a = ramp.advance(period) if k else ramp.value
        samples = []
        for c in (0, 1):
            y = plants[c].measured_position()
            samples.append((y, filters[c].update(y, period)))
            history[c].append(samples[c])
            if len(history[c]) > n + 1:
                history[c].pop(0)
        efforts = []
        for c in (0, 1):
            peer = history[1 - c][0] if len(history[1 - c]) == n + 1 else history[1 - c][-1]
            efforts.append(
                coupling_effort(config, roles[c], a, model, samples[c][0], samples[c][1], *peer)
            )
        phase = min(t, scenario.motion_time) / scenario.motion_period
        target = [
            rest[0] + amplitude * 0.5 * (1.0 - math.cos(2.0 * math.pi * phase)),
            rest[1],
        ]
        for c in (0, 1):
            rec_q[c, k], rec_qd[c, k], rec_u[c, k] = plants[c].q, plants[c].qd, efforts[c]
            hand = hand_k[c] * (target[c] - plants[c].q) - hand_b[c] * plants[c].qd
            plants[c].step(in_force[c], period, external=hand)
            in_force[c] = plants[c].realised_effort(efforts[c])
        rec_a[k] = a
        tip[k] = float(
            np.linalg.norm(model.tip_position(rec_q[0, k]) - model.tip_position(rec_q[1, k]))
        )
    return PairResult(
        time=np.arange(ticks) * period,
        q=rec_q,
        qd=rec_qd,
        effort=rec_u,
        authority=rec_a,
        tip_distance=tip,
        target_stop=scenario.motion_time,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m arash_control.training.stability [--hands K_h B_h ...]``: print the tables."""
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.training.stability",
        description="Spectral radius of the linearised coupled consoles (docs/training.md).",
    )
    parser.add_argument("--max-delay", type=int, default=30, help="ticks searched for the margin")
    parser.add_argument(
        "--pose", type=float, nargs=3, default=None, help="rad rad m (default: emulator pose)"
    )
    parser.add_argument(
        "--hand",
        type=float,
        nargs=4,
        default=(300.0, 5.0, 50.0, 1.0),
        metavar=("KT", "BT", "KS", "BS"),
        help="trainer's and trainee's hand K_h [N/m], B_h [N s/m] for the table with hands "
        "(default %(default)s; hands.<role> of config/training.yaml when it has them)",
    )
    parser.add_argument("--gravity-mismatch", action="store_true", help="cad against identified")
    parser.add_argument("--coulomb-slope", action="store_true", help="linearise the smooth sign")
    args = parser.parse_args(argv)
    config = CouplingConfig.load()
    options = Options(gravity_mismatch=args.gravity_mismatch, coulomb_slope=args.coulomb_slope)
    pose = args.pose
    hands = (
        hand_from_config("trainer") or Hand(args.hand[0], args.hand[1]),
        hand_from_config("trainee") or Hand(args.hand[2], args.hand[3]),
    )
    print(
        f"coupling: K = {config.stiffness.tolist()}, B = {config.damping.tolist()}, feed-forward "
        f"viscous {config.feedforward.viscous}, elasticity {config.feedforward.elasticity}; "
        f"pose {pose or 'emulator initial'}; options {options}"
    )
    for title, hand_pair in (
        ("free consoles (no hands)", (None, None)),
        (f"with hands: trainer {hands[0]}, trainee {hands[1]}", hands),
    ):
        rows = table(config, max_delay=args.max_delay, pose=pose, hands=hand_pair, options=options)
        print()
        print(
            format_table(
                rows, f"spectral radius, {title}; n = extra ticks of peer delay", args.max_delay
            )
        )
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (ConfigError, CouplingError, StabilityError) as exc:
        print(f"stability: {exc}", file=sys.stderr)
        sys.exit(2)
