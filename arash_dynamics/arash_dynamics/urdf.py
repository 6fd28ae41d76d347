"""URDF of the console, generated from ``config/mechanism.yaml`` (its only source of numbers).

The closed chain is opened as the spec suggests: the two parallelogram couplers hang on the psi
link through revolute joints about y whose angle is ``-psi`` (``<mimic joint="psi"
multiplier="-1"/>``). Every pivot sits on the phi axis at the RCM: offsets of a pivot along the
phi axis drop out of the dynamics, and with the psi pivot at the RCM the instrument tip is a
fixed frame of the insertion carriage.

Frames (links): ``world`` (z up, for ROS tools) -> ``base_link`` (REP-105's robot base: the
same pose as ``world``, z up per REP-103) -> ``arash_base`` (the paper's base frame XYZ, X up;
``base_link_to_arash_base`` is ``Ry(-pi/2)``, which takes B's X onto z) -> ``mechanism_base``
(``Ry(theta)``) -> ``yoke`` (joint ``phi``) -> ``parallelogram_link`` (joint ``psi``) -> ... ->
``insertion_carriage`` (joint ``d``) -> ``instrument_tip`` (the tool tip); plus ``rcm``.

Visual geometry (``<visual>``, simple shapes; no ``<collision>``) lets RViz and Foxglove draw the
console, not only its frames. It is drawn from the spec's dimensions (``l1..l5``, ``lx46``,
``lz46``, ``alpha``) and each body's centre of mass (a bar from the body's pivot through its
centre of mass and as far again, so the picture shows where each body's mass sits); the
instrument's shaft and handle (:data:`INSTRUMENT_SHAFT`, :data:`INSTRUMENT_HANDLE`) are not in
the spec and are illustrative. The visuals carry no mass: the dynamics (``<inertial>``) is the
same with or without them.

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
#: REP-105's name of the robot's base frame (z up, REP-103); same pose as ``world``.
BASE_LINK_FRAME = "base_link"

#: Drawn thickness of the links [m] (square section of a bar; radius of a column).
LINK_WIDTH = 0.008
#: The instrument (illustrative, not in the spec): shaft (radius, length behind the tip) and
#: handle (radius, length behind the shaft) [m]; a 20 G vitrector shaft is 0.9 mm across.
INSTRUMENT_SHAFT = (0.00045, 0.032)
INSTRUMENT_HANDLE = (0.006, 0.10)
#: rgba of the materials the visuals name.
MATERIALS = {
    "frame_grey": (0.55, 0.57, 0.60, 1.0),
    "link_blue": (0.20, 0.40, 0.75, 1.0),
    "coupler_orange": (0.90, 0.55, 0.15, 1.0),
    "weight_dark": (0.25, 0.25, 0.28, 1.0),
    "instrument_steel": (0.85, 0.85, 0.88, 1.0),
    "rcm_red": (0.85, 0.10, 0.10, 1.0),
}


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


def _box(size, xyz, rpy, material: str) -> tuple[str, tuple, tuple, tuple, str]:
    return ("box", tuple(size), tuple(xyz), tuple(rpy), material)


def _cylinder(radius, length, xyz, rpy, material: str) -> tuple[str, tuple, tuple, tuple, str]:
    return ("cylinder", (radius, length), tuple(xyz), tuple(rpy), material)


def _sphere(radius, xyz, material: str) -> tuple[str, tuple, tuple, tuple, str]:
    return ("sphere", (radius,), tuple(xyz), (0.0, 0.0, 0.0), material)


def _bar(end, material: str, width: float = LINK_WIDTH):
    """A box from the link's origin to ``end`` (x, 0, z) in the link's frame."""
    x, _, z = end
    length = math.hypot(x, z)
    # Ry(beta) takes the box's long axis x onto (cos beta, 0, -sin beta) = (x, 0, z) / length.
    beta = -math.atan2(z, x)
    return _box((length, width, width), (x / 2.0, 0.0, z / 2.0), (0.0, beta, 0.0), material)


def visual_shapes(mechanism: MechanismConfig, params: ParameterSet) -> dict[str, list[tuple]]:
    """The visual shapes per link: ``(kind, dimensions, xyz, rpy, material)``.

    ``kind`` is ``box`` (dimensions: size x, y, z), ``cylinder`` (radius, length along its z) or
    ``sphere`` (radius) [m]; ``xyz``/``rpy`` its origin in the link's frame. Dimensions come from
    the geometry and each body's centre of mass (module docstring).
    """
    geo = mechanism.geometry
    com = {b.name: np.asarray(b.com, dtype=float) for b in params.bodies}
    half = LINK_WIDTH / 2.0
    shaft_r, shaft_l = INSTRUMENT_SHAFT
    handle_r, handle_l = INSTRUMENT_HANDLE
    # The tip frame in the carriage: xyz (-l5, 0, 0), rpy (0, alpha, 0); its z is the tool axis.
    tip = np.array([-geo.l5, 0.0, 0.0])
    axis = np.array([math.sin(geo.alpha), 0.0, math.cos(geo.alpha)])
    tool = (0.0, geo.alpha, 0.0)
    shaft_mid = tip - axis * (shaft_l / 2.0)
    handle_mid = tip - axis * (shaft_l + handle_l / 2.0)
    coupler = {name: 2.0 * abs(float(com[name][2])) for name in ("coupler_a", "coupler_b")}
    counterweight_x = float(com["counterweight_arm"][0])
    return {
        BASE_FRAME: [
            # The base plate under the console (B's X is up: the plate is thin along X).
            _box((0.01, 0.16, 0.16), (-0.005, 0.0, 0.0), (0, 0, 0), "frame_grey"),
        ],
        "mechanism_base": [
            # The phi bearing: the first l1 of the phi axis.
            _cylinder(0.02, geo.l1, (0.0, 0.0, geo.l1 / 2.0), (0, 0, 0), "frame_grey"),
        ],
        "yoke": [
            # The yoke's column along the phi axis, from l1 to l1 + l2 + l3 (the spec's lengths).
            _cylinder(
                half,
                geo.l2 + geo.l3,
                (0.0, 0.0, geo.l1 + (geo.l2 + geo.l3) / 2.0),
                (0, 0, 0),
                "frame_grey",
            ),
        ],
        RCM_FRAME: [_sphere(0.003, (0.0, 0.0, 0.0), "rcm_red")],
        "parallelogram_link": [_bar((geo.l5, 0.0, 0.0), "link_blue")],
        "parallelogram_link_2": [_bar((geo.lx46, 0.0, geo.lz46), "link_blue")],
        "counterweight_arm": [
            _bar((2.0 * counterweight_x, 0.0, 0.0), "weight_dark"),
            _cylinder(
                0.018, 0.03, (counterweight_x * 2.0, 0.0, 0.0), (math.pi / 2, 0, 0), "weight_dark"
            ),
        ],
        "tool_holder": [
            # The instrument guide: along the tool axis, centred on the holder's pivot.
            _box((0.016, 0.016, 0.04), (0.0, 0.0, 0.0), tool, "link_blue"),
        ],
        "coupler_a": [
            _box(
                (LINK_WIDTH, LINK_WIDTH, coupler["coupler_a"]),
                (0.0, 0.0, coupler["coupler_a"] / 2.0),
                (0, 0, 0),
                "coupler_orange",
            )
        ],
        "coupler_b": [
            _box(
                (LINK_WIDTH, LINK_WIDTH, coupler["coupler_b"]),
                (0.0, 0.0, coupler["coupler_b"] / 2.0),
                (0, 0, 0),
                "coupler_orange",
            )
        ],
        "insertion_carriage": [
            _box((0.02, 0.012, 0.03), (0.0, 0.0, 0.0), tool, "link_blue"),
            _cylinder(shaft_r, shaft_l, tuple(shaft_mid), tool, "instrument_steel"),
            _cylinder(handle_r, handle_l, tuple(handle_mid), tool, "instrument_steel"),
        ],
    }


def _visual(shape: tuple, indent: str) -> str:
    kind, dims, xyz, rpy, material = shape
    if kind == "box":
        geometry = f'<box size="{_vec(dims)}"/>'
    elif kind == "cylinder":
        geometry = f'<cylinder radius="{_f(dims[0])}" length="{_f(dims[1])}"/>'
    else:
        geometry = f'<sphere radius="{_f(dims[0])}"/>'
    return (
        f"{indent}<visual>\n"
        f'{indent}  <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>\n'
        f"{indent}  <geometry>{geometry}</geometry>\n"
        f'{indent}  <material name="{material}"/>\n'
        f"{indent}</visual>\n"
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

    visuals = visual_shapes(mechanism, params)

    def link(name: str, inertial_body: Body | None = None) -> str:
        inner = "" if inertial_body is None else _inertial(inertial_body, "    ")
        inner += "".join(_visual(shape, "    ") for shape in visuals.get(name, ()))
        if not inner:
            return f"  <link name={quoteattr(name)}/>\n"
        return f"  <link name={quoteattr(name)}>\n{inner}  </link>\n"

    materials = "".join(
        f'  <material name="{name}"><color rgba="{_vec(rgba)}"/></material>\n'
        for name, rgba in MATERIALS.items()
    )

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
        "     world and base_link are z-up; arash_base is the paper's base frame XYZ (X up), base_link_to_arash_base = Ry(-pi/2).\n",
        "     The parallelogram loops are opened: coupler_a/coupler_b turn by -psi (mimic joints).\n",
        "     All pivots sit on the phi axis at the RCM (axial offsets drop out of the dynamics).\n",
        "     Visuals: simple shapes from the spec's lengths and the centres of mass; no mass. -->\n",
        '<robot name="arash_asist">\n',
        materials,
        link(WORLD_FRAME),
        link(BASE_LINK_FRAME),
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
        joint("world_to_base_link", "fixed", WORLD_FRAME, BASE_LINK_FRAME),
        joint(
            "base_link_to_arash_base", "fixed", BASE_LINK_FRAME, BASE_FRAME, rpy=WORLD_TO_BASE_RPY
        ),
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
