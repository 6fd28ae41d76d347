"""The figure of docs/eye.md: the virtual eye in the console's base frame, from the config.

``python -m arash_control.eye.figure [OUT.png]`` (default ``docs/images/eye_frame.png``) draws the
section of the eye in the base frame's X-Z plane (``y = 0``; X up): the globe, the retina's cap,
the no-fly margin, the lens' forbidden sphere, the port (the RCM), the insertion direction, the
tool at the emulator's initial pose inserted 20 mm, and the tasks' targets (projected onto the
plane; the navigation targets off it are drawn hollow). Needs matplotlib.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from arash_dynamics.config import config_dir
from arash_dynamics.model import ConsoleModel

from arash_dynamics.eye_config import EyeConfig, TasksConfig


def draw(out: Path) -> Path:
    """Write the figure to ``out`` (PNG) and return it.

    Raises:
        ImportError: matplotlib is not installed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eye = EyeConfig.load()
    tasks = TasksConfig.load(eye)
    model = ConsoleModel.load("cad")

    def xz(p: np.ndarray) -> tuple[float, float]:
        return 1e3 * p[2], 1e3 * p[0]  # horizontal: base Z [mm]; vertical: base X (up) [mm]

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    c = eye.centre
    # the globe and the retina's cap in the X-Z plane: points c + rho (cos s e1 + sin s e2)
    posterior = -eye.anterior_axis
    e2 = np.cross(np.array([0.0, 1.0, 0.0]), posterior)  # in the X-Z plane, across posterior
    angles = np.linspace(-math.pi, math.pi, 721)

    def ring(rho: float, mask=None):
        pts = np.array([c + rho * (math.cos(s) * posterior + math.sin(s) * e2) for s in angles])
        if mask is not None:
            pts = np.where(mask[:, None], pts, np.nan)
        return 1e3 * pts[:, 2], 1e3 * pts[:, 0]

    on_retina = np.abs(angles) <= eye.retina_cap_half_angle
    ax.plot(*ring(eye.radius), color="0.5", lw=1.0, label=f"globe, R = {eye.radius * 1e3:g} mm")
    ax.plot(*ring(eye.radius, on_retina), color="tab:red", lw=3.0, label="retina (posterior cap)")
    ax.plot(
        *ring(eye.radius - eye.no_fly_margin, on_retina),
        color="tab:red",
        lw=0.8,
        ls="--",
        label=f"no-fly margin {eye.no_fly_margin * 1e3:g} mm",
    )
    lens = plt.Circle(
        xz(eye.lens_centre),
        eye.lens_radius * 1e3,
        color="tab:purple",
        alpha=0.25,
        label="lens: forbidden",
    )
    ax.add_patch(lens)
    ax.plot(*xz(c), "k+", ms=10)
    ax.annotate("centre", xz(c), textcoords="offset points", xytext=(5, -12), fontsize=8)
    ax.plot(*xz(eye.port), "ko", ms=6, label="port = RCM")
    # the tool at (phi, psi) = (0, 15 deg), d = 0 .. -20 mm (inward), and 15 mm of shaft outside
    q0 = np.array([0.0, math.radians(15.0), 0.0])
    tip = model.tip_position(q0 + np.array([0.0, 0.0, -0.020]))
    handle = model.tip_position(q0 + np.array([0.0, 0.0, 0.015]))
    ax.plot(*zip(xz(handle), xz(tip)), color="tab:blue", lw=2.0, label="tool at (0, 15 deg)")
    arrow_end = eye.port + 0.006 * eye.insertion_direction
    ax.annotate(
        "",
        xy=xz(arrow_end),
        xytext=xz(eye.port),
        arrowprops={"arrowstyle": "->", "color": "k"},
    )
    ax.annotate("insertion", xz(arrow_end), textcoords="offset points", xytext=(4, 4), fontsize=8)
    front = c + 1.25 * eye.radius * eye.anterior_axis
    ax.annotate(
        "", xy=xz(front), xytext=xz(c), arrowprops={"arrowstyle": "->", "color": "tab:green"}
    )
    ax.annotate("anterior axis", xz(front), textcoords="offset points", xytext=(4, 0), fontsize=8)
    markers = {"navigation": "o", "anti_tremor": "*", "peel": "s"}
    for name, task in tasks.tasks.items():
        in_plane = np.abs(task.targets[:, 1]) < 1e-6
        for filled in (True, False):
            pick = task.targets[in_plane == filled]
            if len(pick):
                ax.plot(
                    1e3 * pick[:, 2],
                    1e3 * pick[:, 0],
                    markers[name],
                    ms=6,
                    mfc=None if filled else "none",
                    color={"navigation": "tab:orange", "anti_tremor": "gold", "peel": "k"}[name],
                    label=f"{name} targets" if filled or not in_plane.any() else None,
                )
    ax.set_aspect("equal")
    ax.set_xlabel("base Z [mm]")
    ax.set_ylabel("base X (up) [mm]")
    ax.set_title("The virtual eye in the base frame (section y = 0; config/eye.yaml)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """Write the figure (module docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else config_dir().parent / "docs" / "images" / "eye_frame.png"
    print(draw(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
