"""ORACLE: the Python twin of the native plant (arash_driver/native/emulator/plant.cpp, what the emulator
runs; :func:`arash_driver.plant.native_plant` builds it). Run by the closed-loop tools and the
tests beside the native one.

Physics of the emulated console: rigid bodies, joint losses, end stops, encoders, DAC. No rclpy.

The plant integrates ``M(q) qdd + C(q, qd) qd + g(q) + tau_loss = tau_applied + tau_external``
with ``tau_loss = Fv qd + Fc sign(qd) + Ke q`` (docs/spec/mechanism.md, joint losses) and, past
the mechanical end stops, a spring-damper (docs/spec/console.md). The rigid-body truth is a
:class:`~arash_dynamics.model.ConsoleModel` (by default the ``identified`` set: the controllers'
nominal model is ``cad``, so the emulator is not a mirror of the controller).

Integration, per sub-step of length ``h`` (semi-implicit Euler with a friction impulse):

1. ``A = M + h D`` with ``D`` the viscous (and active end-stop) damping: damping is implicit,
   so the stiff d axis (mass ~0.04 kg against 8.6 N s/m, 50 N s/m past a stop) is stable at
   any sub-step.
2. Free velocity ``v_free = A^-1 (M v + h (tau - C v - g - K q - K_stop penetration))``: the
   springs stay explicit (symplectic Euler conserves their energy; ``omega h`` is 0.035 for the
   d-axis end stop at 10 sub-steps, far inside the stability limit 2), where an implicit spring
   would damp the cable elasticity's oscillation numerically.
3. Coulomb friction as a velocity-level impulse ``lambda`` with ``|lambda_i| <= Fc_i h``:
   projected Gauss-Seidel on ``W = A^-1``, then an exact solve on the joints that stick, so a
   joint whose free velocity the impulse can cancel stops at exactly zero velocity (and stays
   at exactly the same position).
4. ``q += h v``.

Effort is held constant over :meth:`ConsolePlant.step` (the zero-order hold of a 1 ms tick).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from typing import Sequence

import numpy as np
import pinocchio as pin

from arash_dynamics.config import ConsoleConfig, MechanismConfig
from arash_dynamics.model import ConsoleModel, joint_vector

from ..calibration import DriveTrain


from ..plant import EndStops, PlantError, PlantOptions, initial_pose_from_config

#: Projected Gauss-Seidel sweeps for the friction impulse: the 2x2 problem converges in a few;
#: the exact active-set solve afterwards removes what is left on the sticking joints.
_PGS_SWEEPS = 8
_PGS_TOLERANCE = 1e-15


class ConsolePlant:
    """The emulated mechanism with its drive train: integrate, sense, actuate.

    Not thread-safe (one Pinocchio data per instance). Typical use by a control test::

        plant = ConsolePlant()
        for _ in range(30000):
            q_measured = plant.measured_position()
            plant.step(plant.realised_effort(controller(q_measured)))
    """

    def __init__(
        self,
        options: PlantOptions = PlantOptions(),
        *,
        initial_pose=None,
        model: ConsoleModel | None = None,
        mechanism: MechanismConfig | None = None,
        console: ConsoleConfig | None = None,
    ):
        """Build the plant at rest at ``initial_pose``.

        Args:
            options: what is modelled (:class:`PlantOptions`).
            initial_pose: ``[phi, psi, d]`` [rad, rad, m]; default ``emulator.initial_pose``.
            model: the rigid-body truth (default ``ConsoleModel.load(options.truth_params)``;
                when given, ``options.truth_params`` is not used).
            mechanism, console: already loaded configuration (default: load ``config/``).

        Raises:
            PlantError: the initial pose is malformed or past an end stop.
            ConfigError, ParameterSetError: malformed configuration or unknown parameter set.
        """
        if not isinstance(options, PlantOptions):
            raise PlantError(f"options must be PlantOptions, got {type(options).__name__}")
        if mechanism is None:
            mechanism = model.mechanism if model is not None else MechanismConfig.load()
        console = console if console is not None else ConsoleConfig.load()
        if model is None:
            model = ConsoleModel.load(options.truth_params, mechanism=mechanism)
        self.options = options
        self.model = model
        self.end_stops = EndStops.from_config(mechanism, console)
        losses = options.truth_losses(model.joint_losses)
        self._viscous = np.array(losses.viscous, dtype=float)
        self._coulomb = np.array(losses.coulomb, dtype=float)
        self._elasticity = np.array(losses.elasticity, dtype=float)
        self._friction_joints = tuple(int(i) for i in np.flatnonzero(self._coulomb > 0.0))
        # Plain-float copies for the scalar inner loop.
        self._viscous_list = self._viscous.tolist()
        self._elasticity_list = self._elasticity.tolist()
        self._coulomb_list = self._coulomb.tolist()
        self._stop_lower = self.end_stops.lower.tolist()
        self._stop_upper = self.end_stops.upper.tolist()
        self._stop_stiffness = self.end_stops.stiffness.tolist()
        self._stop_damping = self.end_stops.damping.tolist()
        #: Drive train of the console (DAC codes <-> effort, counts <-> joint as the host sees them).
        self.drive_train = DriveTrain(console.calibration)
        scaled = dataclasses.replace(
            console.calibration,
            counts_per_motor_rev=console.calibration.counts_per_motor_rev * options.encoder_scale,
        )
        #: The emulated encoder: ``encoder_scale`` times the resolution of the real one.
        self.encoder = DriveTrain(scaled)
        # Lean path to Pinocchio (the step runs 10^4..10^6 times): the model's own expanded tree
        # and map, our own data; test_plant checks it against ConsoleModel.mass_matrix & co.
        self._pin_model = model.pinocchio_model
        self._pin_data = self._pin_model.createData()
        self._G = np.ascontiguousarray(model.tree_map)
        # Each tree joint follows one console joint with a sign (G has one nonzero per row) ...
        if not np.all(np.count_nonzero(self._G, axis=1) == 1):
            raise PlantError("the model's tree map must have one nonzero entry per tree joint")
        self._tree_rows = tuple(
            (int(np.flatnonzero(row)[0]), float(row[np.flatnonzero(row)[0]])) for row in self._G
        )
        # ... so M[a][b] = sum of s_i s_j M_tree[i][j] over tree joints i of a, j of b (upper triangle).
        self._mass_terms = tuple(
            (
                a,
                b,
                tuple(
                    (min(i, j), max(i, j), si * sj)
                    for i, (ja, si) in enumerate(self._tree_rows)
                    if ja == a
                    for j, (jb, sj) in enumerate(self._tree_rows)
                    if jb == b
                ),
            )
            for a in range(3)
            for b in range(a, 3)
        )
        # ... and the same as indices into the row-major flat tree matrix (one subscript a term).
        size = len(self._tree_rows)
        self._mass_flat = tuple(
            (a, b, tuple((i * size + j, coefficient) for i, j, coefficient in terms))
            for a, b, terms in self._mass_terms
        )
        pose = initial_pose_from_config(console) if initial_pose is None else initial_pose
        self._q = np.zeros(3)
        self._qd = np.zeros(3)
        self.time = 0.0
        self.reset(pose)

    # ------------------------------------------------------------------ state
    @property
    def q(self) -> np.ndarray:
        """True joint positions [rad, rad, m] (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """True joint velocities [rad/s, rad/s, m/s] (a copy)."""
        return self._qd.copy()

    def reset(self, q, qd=None, *, time: float = 0.0) -> None:
        """Put the plant at ``q`` with velocity ``qd`` (default at rest) and set its clock [s].

        Raises:
            PlantError: malformed ``q``/``qd``, or ``q`` past an end stop.
        """
        q = self._vector(q, "q")
        qd = np.zeros(3) if qd is None else self._vector(qd, "qd")
        if self.options.end_stops and np.any(self.end_stops.penetration(q) != 0.0):
            raise PlantError(
                f"pose {q.tolist()} lies past the end stops [{self.end_stops.lower.tolist()}, "
                f"{self.end_stops.upper.tolist()}]"
            )
        self._q, self._qd, self.time = q, qd, float(time)

    # ------------------------------------------------------------------ integration
    def step(self, effort, dt: float = 0.001, *, external=None) -> None:
        """Integrate ``dt`` seconds with ``effort`` held constant (zero-order hold).

        Args:
            effort: joint efforts the actuators apply [N m, N m, N] (already quantised and
                saturated: see :meth:`applied_effort`, :meth:`realised_effort`).
            dt: duration [s], split into ``options.substeps`` sub-steps.
            external: further joint torques (3,), e.g. :meth:`tip_force_torque` of a hand force.

        Raises:
            PlantError (a ValueError): a NaN/inf or malformed input, a non-positive ``dt``, or a
                state that became non-finite (the state is then left as it was before the step).
        """
        tau = self._vector(effort, "effort")
        if external is not None:
            tau = tau + self._vector(external, "external")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
            raise PlantError(f"dt must be a finite time > 0 s, got {dt!r}")
        h = float(dt) / self.options.substeps
        tau = tau.tolist()
        qs, vs = self._q.tolist(), self._qd.tolist()
        for _ in range(self.options.substeps):
            qs, vs = self._substep(qs, vs, tau, h)
        q, qd = np.array(qs), np.array(vs)
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise PlantError(
                f"the state became non-finite (q={q.tolist()}, qd={qd.tolist()}) at t={self.time:.6f} s"
            )
        self._q, self._qd = q, qd
        self.time += float(dt)

    def _mass_and_bias(
        self, q: Sequence[float], qd: Sequence[float]
    ) -> tuple[list[list[float]], list[float]]:
        """``M(q)`` and ``C(q, qd) qd + g(q)`` (as lists) on the expanded tree, as ConsoleModel
        computes them: ``G^T M_tree G`` and ``G^T nle_tree``, summed over G's nonzero entries in
        plain floats (numpy's per-call overhead on 5x5 matrices is most of the cost otherwise)."""
        model, data, rows = self._pin_model, self._pin_data, self._tree_rows
        qt = np.array([sign * q[joint] for joint, sign in rows])
        vt = np.array([sign * qd[joint] for joint, sign in rows])
        # flat, row-major: read at min(i, j) * size + max(i, j), the upper triangle
        tree = pin.crba(model, data, qt).ravel().tolist()
        tree_bias = pin.nonLinearEffects(model, data, qt, vt).tolist()
        mass = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        for a, b, terms in self._mass_flat:
            value = 0.0
            for index, coefficient in terms:
                value += coefficient * tree[index]
            mass[a][b] = mass[b][a] = value
        bias = [0.0, 0.0, 0.0]
        for i, (joint, sign) in enumerate(rows):
            bias[joint] += sign * tree_bias[i]
        return mass, bias

    def _substep(self, qs: list[float], vs: list[float], tau: list[float], h: float):
        """One semi-implicit Euler sub-step (module docstring) on lists ``q``, ``qd``. Scalar
        Python on purpose: for 3x3 problems it is several times faster than numpy's per-call
        overhead; written out per joint (the loops and lists of three cost a third of a step)."""
        m, bias = self._mass_and_bias(qs, vs)
        q0, q1, q2 = qs
        v0, v1, v2 = vs
        d0, d1, d2 = self._viscous_list  # the implicit damping, the end stops' added below
        e0, e1, e2 = self._elasticity_list
        f0 = tau[0] - bias[0] - e0 * q0
        f1 = tau[1] - bias[1] - e1 * q1
        f2 = tau[2] - bias[2] - e2 * q2
        if self.options.end_stops:
            upper, lower = self._stop_upper, self._stop_lower
            stiffness, damping = self._stop_stiffness, self._stop_damping
            if q0 > upper[0] or q0 < lower[0]:
                past = q0 - upper[0] if q0 > upper[0] else q0 - lower[0]
                if past != 0.0:
                    d0 += damping[0]
                    f0 -= stiffness[0] * past
            if q1 > upper[1] or q1 < lower[1]:
                past = q1 - upper[1] if q1 > upper[1] else q1 - lower[1]
                if past != 0.0:
                    d1 += damping[1]
                    f1 -= stiffness[1] * past
            if q2 > upper[2] or q2 < lower[2]:
                past = q2 - upper[2] if q2 > upper[2] else q2 - lower[2]
                if past != 0.0:
                    d2 += damping[2]
                    f2 -= stiffness[2] * past
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
        # A = M + h D (symmetric) and W = A^-1 by cofactors
        a00, a11, a22 = m00 + h * d0, m11 + h * d1, m22 + h * d2
        c00 = a11 * a22 - m12 * m21
        c01 = m12 * m20 - m10 * a22
        c02 = m10 * m21 - a11 * m20
        inv_det = 1.0 / (a00 * c00 + m01 * c01 + m02 * c02)
        c11 = a00 * a22 - m02 * m20
        c12 = m01 * m20 - a00 * m21
        c22 = a00 * a11 - m01 * m10
        w00, w01, w02 = c00 * inv_det, c01 * inv_det, c02 * inv_det
        w11, w12, w22 = c11 * inv_det, c12 * inv_det, c22 * inv_det
        r0 = m00 * v0 + m01 * v1 + m02 * v2 + h * f0
        r1 = m10 * v0 + m11 * v1 + m12 * v2 + h * f1
        r2 = m20 * v0 + m21 * v1 + m22 * v2 + h * f2
        velocity = [
            w00 * r0 + w01 * r1 + w02 * r2,
            w01 * r0 + w11 * r1 + w12 * r2,
            w02 * r0 + w12 * r1 + w22 * r2,
        ]
        if self._friction_joints:
            w = [[w00, w01, w02], [w01, w11, w12], [w02, w12, w22]]
            velocity = self._friction_impulse(velocity, w, h)
        return [q0 + h * velocity[0], q1 + h * velocity[1], q2 + h * velocity[2]], velocity

    def _friction_impulse(self, v: list[float], W: list[list[float]], h: float) -> list[float]:
        """Velocity after the Coulomb impulse: ``v = v_free + W lambda``, ``|lambda_i| <= Fc_i h``.

        ``v`` is the free velocity (modified in place and returned), ``W = A^-1``.
        """
        joints = self._friction_joints
        coulomb = self._coulomb_list
        bound = [coulomb[0] * h, coulomb[1] * h, coulomb[2] * h]
        lam = [0.0, 0.0, 0.0]
        w0, w1, w2 = W
        for _ in range(_PGS_SWEEPS):
            largest = 0.0
            for i in joints:
                limit, before = bound[i], lam[i]
                new = before - v[i] / W[i][i]
                # min(limit, max(-limit, new)) as the builtins pick (a NaN gives -limit)
                if not new > -limit:
                    new = -limit
                if not new < limit:
                    new = limit
                change = new - before
                if change != 0.0:
                    lam[i] = new
                    v[0] += w0[i] * change
                    v[1] += w1[i] * change
                    v[2] += w2[i] * change
                    size = abs(change)
                    if size > largest:
                        largest = size
            if largest <= _PGS_TOLERANCE:
                break
        # Exact solve on the sticking joints (impulse inside its bound): their velocity is 0.
        stuck = [i for i in joints if abs(lam[i]) < bound[i] * (1.0 - 1e-9)]
        if len(stuck) == 1:
            (i,) = stuck
            change = [-v[i] / W[i][i]]
        elif len(stuck) == 2:
            i, j = stuck
            det = W[i][i] * W[j][j] - W[i][j] * W[j][i]
            change = [
                (-v[i] * W[j][j] + v[j] * W[i][j]) / det,
                (-v[j] * W[i][i] + v[i] * W[j][i]) / det,
            ]
        elif stuck:
            sub = np.array([[W[i][j] for j in stuck] for i in stuck])
            change = np.linalg.solve(sub, -np.array([v[i] for i in stuck])).tolist()
        else:
            return v
        if all(abs(lam[i] + c) <= bound[i] for i, c in zip(stuck, change)):
            for i, c in zip(stuck, change):
                v[0] += W[0][i] * c
                v[1] += W[1][i] * c
                v[2] += W[2][i] * c
            for i in stuck:
                v[i] = 0.0
        return v

    # ------------------------------------------------------------------ sensing and actuation
    def counts(self) -> tuple[int, int, int]:
        """Encoder counts of the true position: ``floor`` of the motor side, ``encoder_scale`` x."""
        return self.encoder.joint_to_counts(self._q)

    def measured_position(self) -> np.ndarray:
        """Joint positions the counts stand for (exact when ``count_quantisation`` is off)."""
        if not self.options.count_quantisation:
            return self._q.copy()
        return self.encoder.counts_to_joint(self.counts())

    def applied_effort(self, dac) -> np.ndarray:
        """Joint efforts [N m, N m, N] the amplifiers apply for DAC codes (3,).

        Codes are rounded to integers (unless ``dac_quantisation`` is off) and saturated at
        full scale (-32768 is applied as -32767).

        Raises:
            PlantError: malformed or non-finite codes.
        """
        codes = self._vector(dac, "dac")
        if self.options.dac_quantisation:
            codes = np.rint(codes)
        return self.drive_train.dac_to_effort(codes)

    def realised_effort(self, effort) -> np.ndarray:
        """The effort the console applies when a host asks for ``effort`` (3,).

        With DAC quantisation: through ``DriveTrain.effort_to_dac`` (round, saturate) and back;
        without: only saturated at the DAC's full scale.

        Raises:
            PlantError: malformed or non-finite effort.
        """
        effort = self._vector(effort, "effort")
        if self.options.dac_quantisation:
            return self.drive_train.dac_to_effort(self.drive_train.effort_to_dac(effort))
        limit = self.drive_train.max_effort
        return np.clip(effort, -limit, limit)

    def tip_force_torque(self, force) -> np.ndarray:
        """Joint torques ``J_v(q)^T F`` of a force ``F`` [N] at the tip, in the base frame."""
        return self.model.jacobian(self._q)[:3].T @ self._vector(force, "force")

    # ------------------------------------------------------------------ energy and losses
    def energy(self) -> float:
        """Kinetic + gravitational + elastic energy [J] (elastic: the cables, and the end-stop
        springs when compressed; each only when modelled)."""
        q, qd = self._q, self._qd
        mass, _bias = self._mass_and_bias(q.tolist(), qd.tolist())
        total = 0.5 * float(qd @ np.array(mass) @ qd) + self.model.potential_energy(q)
        total += 0.5 * float(self._elasticity @ (q * q))
        if self.options.end_stops:
            past = self.end_stops.penetration(q)
            total += 0.5 * float(self.end_stops.stiffness @ (past * past))
        return total

    def loss_torque(self, q, qd) -> np.ndarray:
        """``Fv qd + Fc sign(qd) + Ke q`` with the terms switched on in the options (3,).

        At ``qd_i = 0`` the Coulomb term is taken as 0 (in the plant it is then whatever holds
        the joint, up to ``Fc_i``).
        """
        q = self._vector(q, "q")
        qd = self._vector(qd, "qd")
        return self._viscous * qd + self._coulomb * np.sign(qd) + self._elasticity * q

    @staticmethod
    def _vector(value, name: str) -> np.ndarray:
        try:
            return joint_vector(value, name)
        except ValueError as exc:
            raise PlantError(str(exc)) from exc


# ---------------------------------------------------------------------- the native port
# ---------------------------------------------------------------------- benchmark
def benchmark(
    seconds: float = 30.0, *, substeps: int = 10, progress: bool = True
) -> dict[str, float]:
    """Time the plant as a control test uses it: ``seconds`` of emulated time at 1 kHz, a
    gravity-compensating controller with a 0.5 Hz sine on top (the mechanism moves, friction
    sticks and slips). Returns wall and CPU seconds and microseconds per tick."""
    plant = ConsolePlant(PlantOptions(substeps=substeps))
    model = plant.model
    amplitude = np.array([0.05, 0.05, 0.5])
    ticks = int(round(seconds * 1000))
    wall, cpu = time.perf_counter(), time.process_time()
    for tick in range(ticks):
        wave = amplitude * math.sin(math.pi * tick * 1e-3)
        plant.step(plant.realised_effort(model.gravity(plant.measured_position()) + wave))
        if progress and tick and tick % 5000 == 0:
            print(
                f"benchmark: {tick / 1000:.0f} of {seconds:.0f} s emulated",
                file=sys.stderr,
                flush=True,
            )
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {
        "emulated_s": seconds,
        "substeps": substeps,
        "wall_s": wall,
        "cpu_s": cpu,
        "us_per_tick_wall": wall / ticks * 1e6,
        "us_per_tick_cpu": cpu / ticks * 1e6,
    }


def main(args: Sequence[str] | None = None) -> int:
    """``python -m arash_driver.reference.plant [--seconds 30] [--substeps 10]``: print the benchmark."""
    parser = argparse.ArgumentParser(
        prog="python -m arash_driver.reference.plant", description=benchmark.__doc__
    )
    parser.add_argument(
        "--seconds", type=float, default=30.0, help="emulated seconds (default %(default)s)"
    )
    parser.add_argument(
        "--substeps", type=int, default=10, help="sub-steps per 1 ms tick (default %(default)s)"
    )
    options = parser.parse_args(args)
    if not (options.seconds > 0 and options.substeps >= 1):
        parser.error("--seconds must be > 0 and --substeps >= 1")
    result = benchmark(options.seconds, substeps=options.substeps)
    print(
        f"plant: {result['emulated_s']:.0f} s emulated at 1 kHz x {result['substeps']} sub-steps in "
        f"{result['wall_s']:.1f} s wall ({result['cpu_s']:.1f} s CPU): "
        f"{result['us_per_tick_wall']:.0f} us/tick wall, {result['us_per_tick_cpu']:.0f} us/tick CPU"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
