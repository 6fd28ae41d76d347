"""URDF of the console, generated from ``config/mechanism.yaml`` (its only source of numbers).

The closed chain is opened as the spec suggests: the two parallelogram couplers hang on the psi
link through revolute joints about y whose angle is ``-psi`` (``<mimic joint="psi"
multiplier="-1"/>``). Every pivot sits on the phi axis at the RCM: offsets of a pivot along the
phi axis drop out of the dynamics, and with the psi pivot at the RCM the instrument tip is a
fixed frame of the insertion carriage.

Frames (links): ``world`` (z up, for ROS tools) -> ``arash_base`` (the paper's base frame XYZ,
X up; ``world_to_arash_base`` is ``Ry(-pi/2)``, which takes B's X onto world z) ->
``mechanism_base`` (``Ry(theta)``) -> ``yoke`` (joint ``phi``) -> ``parallelogram_link`` (joint
``psi``) -> ... -> ``insertion_carriage`` (joint ``d``) -> ``instrument_tip``; plus ``rcm``.

``python -m arash_dynamics.urdf [--params cad] [--output config/arash.urdf]`` writes it.
"""

from __future__ import annotations

import argparse
import math
import sys
from xml.sax.saxutils import quoteattr

import numpy as np

from .config import Body, ConsoleConfig, MechanismConfig, ParameterSet, config_dir

#: Paper base frame B expressed in the z-up world frame: rotation Ry(-pi/2) (B.x = world z).
WORLD_TO_BASE_RPY = (0.0, -math.pi / 2.0, 0.0)
BASE_FRAME = "arash_base"
TIP_FRAME = "instrument_tip"
RCM_FRAME = "rcm"
WORLD_FRAME = "world"


def _f(value: float) -> str:
    return repr(float(value))


def _vec(values) -> str:
    return " ".join(_f(v) for v in values)


def _inertial(body: Body, indent: str) -> str:
    tensor = body.inertia_tensor()
    return (
        f"{indent}<inertial>\n"
        f'{indent}  <origin xyz="{_vec(body.com)}" rpy="0 0 0"/>\n'
        f'{indent}  <mass value="{_f(body.mass)}"/>\n'
        f'{indent}  <inertia ixx="{_f(tensor[0, 0])}" ixy="{_f(tensor[0, 1])}" ixz="{_f(tensor[0, 2])}"'
        f' iyy="{_f(tensor[1, 1])}" iyz="{_f(tensor[1, 2])}" izz="{_f(tensor[2, 2])}"/>\n'
        f"{indent}</inertial>\n"
    )


def generate_urdf(
    mechanism: MechanismConfig,
    params: ParameterSet,
    *,
    effort_limit: np.ndarray | None = None,
    velocity_limit: np.ndarray | None = None,
) -> str:
    """Return the URDF text of the console for one parameter set.

    ``effort_limit`` and ``velocity_limit`` (joint order phi, psi, d) only fill the URDF's
    ``<limit>`` attributes; the dynamics does not use them. Default: ``console.yaml``'s.
    """
    if effort_limit is None or velocity_limit is None:
        console = ConsoleConfig.load()
        effort_limit = console.effort_limit if effort_limit is None else effort_limit
        velocity_limit = console.velocity_limit if velocity_limit is None else velocity_limit
    geo = mechanism.geometry
    lower, upper = mechanism.workspace_lower, mechanism.workspace_upper
    body = {b.name: b for b in params.bodies}
    axis_d = (math.sin(geo.alpha), 0.0, math.cos(geo.alpha))

    def link(name: str, inertial_body: Body | None = None) -> str:
        if inertial_body is None:
            return f"  <link name={quoteattr(name)}/>\n"
        return f"  <link name={quoteattr(name)}>\n{_inertial(inertial_body, '    ')}  </link>\n"

    def joint(
        name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None, limit=None, mimic=None
    ):
        text = f"  <joint name={quoteattr(name)} type={quoteattr(kind)}>\n"
        text += f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        text += f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>\n'
        if axis is not None:
            text += f'    <axis xyz="{_vec(axis)}"/>\n'
        if limit is not None:
            lo, hi, effort, velocity = limit
            text += f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(effort)}" velocity="{_f(velocity)}"/>\n'
        if mimic is not None:
            text += f'    <mimic joint="{mimic}" multiplier="-1" offset="0"/>\n'
        return text + "  </joint>\n"

    psi_limit = (lower[1], upper[1], effort_limit[1], velocity_limit[1])
    coupler_limit = (-upper[1], -lower[1], effort_limit[1], velocity_limit[1])
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- GENERATED from config/mechanism.yaml by `python -m arash_dynamics.urdf`: do not edit by hand.\n",
        f"     Parameter set: {params.name} ({params.description}).\n",
        "     world is z-up; arash_base is the paper's base frame XYZ (X up), world_to_arash_base = Ry(-pi/2).\n",
        "     The parallelogram loops are opened: coupler_a/coupler_b turn by -psi (mimic joints).\n",
        "     All pivots sit on the phi axis at the RCM (axial offsets drop out of the dynamics). -->\n",
        '<robot name="arash_asist">\n',
        link(WORLD_FRAME),
        link(BASE_FRAME),
        link("mechanism_base"),
        link("yoke", body["yoke"]),
        link(RCM_FRAME),
        link("parallelogram_link", body["parallelogram_link"]),
        link("counterweight_arm", body["counterweight_arm"]),
        link("parallelogram_link_2", body["parallelogram_link_2"]),
        link("tool_holder", body["tool_holder"]),
        link("coupler_a", body["coupler_a"]),
        link("coupler_b", body["coupler_b"]),
        link("insertion_carriage", body["insertion_carriage"]),
        link(TIP_FRAME),
        joint("world_to_arash_base", "fixed", WORLD_FRAME, BASE_FRAME, rpy=WORLD_TO_BASE_RPY),
        joint(
            "base_to_mechanism", "fixed", BASE_FRAME, "mechanism_base", rpy=(0.0, geo.theta, 0.0)
        ),
        joint(
            "phi",
            "revolute",
            "mechanism_base",
            "yoke",
            axis=(0, 0, 1),
            limit=(lower[0], upper[0], effort_limit[0], velocity_limit[0]),
        ),
        joint("yoke_to_rcm", "fixed", "yoke", RCM_FRAME, xyz=(0.0, 0.0, geo.l1234)),
        joint(
            "psi",
            "revolute",
            "yoke",
            "parallelogram_link",
            xyz=(0.0, 0.0, geo.l1234),
            axis=(0, 1, 0),
            limit=psi_limit,
        ),
        joint(
            "counterweight_fixed",
            "fixed",
            "parallelogram_link",
            "counterweight_arm",
            rpy=(0.0, params.psi0, 0.0),
        ),
        joint("parallelogram_link_2_fixed", "fixed", "parallelogram_link", "parallelogram_link_2"),
        joint(
            "tool_holder_fixed",
            "fixed",
            "parallelogram_link",
            "tool_holder",
            xyz=(geo.l5, 0.0, 0.0),
        ),
        joint(
            "coupler_a_joint",
            "revolute",
            "parallelogram_link",
            "coupler_a",
            xyz=(geo.l5, 0.0, 0.0),
            axis=(0, 1, 0),
            limit=coupler_limit,
            mimic="psi",
        ),
        joint(
            "coupler_b_joint",
            "revolute",
            "parallelogram_link",
            "coupler_b",
            xyz=(geo.lx46, 0.0, geo.lz46),
            axis=(0, 1, 0),
            limit=coupler_limit,
            mimic="psi",
        ),
        joint(
            "d",
            "prismatic",
            "tool_holder",
            "insertion_carriage",
            axis=axis_d,
            limit=(lower[2], upper[2], effort_limit[2], velocity_limit[2]),
        ),
        joint(
            "tip_fixed",
            "fixed",
            "insertion_carriage",
            TIP_FRAME,
            xyz=(-geo.l5, 0.0, 0.0),
            rpy=(0.0, geo.alpha, 0.0),
        ),
        "</robot>\n",
    ]
    return "".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Write the console's URDF from config/mechanism.yaml."
    )
    parser.add_argument(
        "--params", default="cad", help="parameter set name or file (default: cad)"
    )
    parser.add_argument(
        "--output", default=None, help="output file (default: stdout; '-' also means stdout)"
    )
    args = parser.parse_args(argv)
    mechanism = MechanismConfig.load()
    text = generate_urdf(mechanism, mechanism.parameter_set(args.params))
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        with open(args.output, "w", encoding="utf-8") as handle:
            handle.write(text)
        print(
            f"wrote {args.output} (parameter set {args.params}) from {config_dir() / 'mechanism.yaml'}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
