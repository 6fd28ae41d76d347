"""Seeded consoles that are not their model: the truths the emulator runs
(``emulator.perturbation`` of ``console.yaml``, :class:`arash_driver.plant.Perturbation`) and
identification is scored against. They are the model's (a parameter set and joint losses drawn
around the nominal ones), so they live here, where the driver and arash_control both may import
them. No rclpy."""

from __future__ import annotations

import numpy as np

from arash_dynamics.config import (
    Body,
    JointLosses,
    ParameterSet,
)


def perturbation_factors(
    bodies: int, seed: int, *, mass_fraction: float, loss_fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """The factors :func:`perturbed_parameter_set` draws for ``seed``: one per body's mass
    (``bodies``,) uniform in ``1 +- mass_fraction``, then (3, 3) for the joint losses uniform in
    ``1 +- loss_fraction`` (rows viscous, Coulomb, elasticity; columns phi, psi, d)."""
    rng = np.random.default_rng(seed)
    masses = rng.uniform(1.0 - mass_fraction, 1.0 + mass_fraction, bodies)
    losses = rng.uniform(1.0 - loss_fraction, 1.0 + loss_fraction, (3, 3))
    return masses, losses


def perturbed_parameter_set(
    params: ParameterSet,
    losses: JointLosses,
    seed: int,
    *,
    mass_fraction: float = 0.10,
    loss_fraction: float = 0.25,
    name: str | None = None,
) -> ParameterSet:
    """A seeded console that differs from ``params``: every body's mass times a factor uniform in
    ``1 +- mass_fraction`` (centres of mass and inertias about them scaled with the mass, i.e. the
    same shape made denser), every joint-loss coefficient times one in ``1 +- loss_fraction``.
    The result carries its losses (``ParameterSet.losses``): written with ``save_parameter_set``
    it is a truth file for the emulator's ``--params``."""
    factors, scale = perturbation_factors(
        len(params.bodies), seed, mass_fraction=mass_fraction, loss_fraction=loss_fraction
    )
    bodies = tuple(
        Body(
            name=b.name,
            mass=b.mass * f,
            com=np.array(b.com),
            ixx=b.ixx * f,
            iyy=b.iyy * f,
            izz=b.izz * f,
            ixy=b.ixy * f,
            ixz=b.ixz * f,
            iyz=b.iyz * f,
        )
        for b, f in zip(params.bodies, factors)
    )
    perturbed = JointLosses(
        viscous=losses.viscous * scale[0],
        coulomb=losses.coulomb * scale[1],
        elasticity=losses.elasticity * scale[2],
    )
    return ParameterSet(
        name=name or f"{params.name}_perturbed_{seed}",
        description=(
            f"{params.name} with masses (and inertias) x U(1 +- {mass_fraction:g}) and joint losses x "
            f"U(1 +- {loss_fraction:g}), seed {seed}"
        ),
        psi0=params.psi0,
        bodies=bodies,
        source=f"perturbed_parameter_set(seed={seed})",
        losses=perturbed,
    )
