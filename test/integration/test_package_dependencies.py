"""Every package's ``package.xml`` declares what its Python code imports.

The imports are read with ``ast`` from every ``.py`` file of the package's Python package
(``<pkg>/<pkg>/**.py``; imports inside functions count too: a lazy import is still needed at run
time). Standard-library modules (``sys.stdlib_module_names``), relative imports and the package
itself are left out; each other top-level name is mapped to its rosdep key (:data:`ROSDEP_KEYS`;
a ROS package imports under its own name) and must be an ``<exec_depend>`` or ``<depend>`` of
that package, or, for a pip-only dependency without a rosdep key, named in a
``<!-- pip: NAME -->`` comment of its ``package.xml``.

A module loaded by name at run time (``importlib.import_module``, e.g. the message packages of
a bag's topics) is not seen.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("arash_control", "arash_driver", "arash_dynamics")
#: The layers, lowest first: a package imports only the packages below it (the model and the
#: config readers; the driver and its native core; control, sessions, training, the eye).
LAYERS = ("arash_dynamics", "arash_driver", "arash_control")

#: Import name -> rosdep key, where the two differ or the name is not a ROS package's.
ROSDEP_KEYS = {
    "yaml": "python3-yaml",
    "numpy": "python3-numpy",
    "matplotlib": "python3-matplotlib",
    "scipy": "python3-scipy",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "pinocchio": "pinocchio",
    "rosbags": "rosbags",
    "mcap": "mcap",
    "mcap_ros2": "mcap-ros2-support",
    "nanobind": "python3-nanobind-dev",
    "foxglove": "foxglove-sdk",
}
#: package.xml tags whose dependencies are there when the code runs.
RUN_TAGS = ("depend", "exec_depend")
PIP_COMMENT = re.compile(r"<!--\s*pip:\s*([A-Za-z0-9_.-]+)")


def imported_modules(source: Path, own: str) -> dict[str, set[str]]:
    """Top-level names imported by the ``.py`` files under ``source`` -> the files importing each
    (relative to ``source``); without the standard library, relative imports and ``own``."""
    found: dict[str, set[str]] = {}
    for path in sorted(source.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top != own and top not in sys.stdlib_module_names:
                    found.setdefault(top, set()).add(path.relative_to(source).as_posix())
    return found


def declared(package_xml: Path) -> set[str]:
    """The run-time dependencies a ``package.xml`` declares (tags and ``pip:`` comments)."""
    text = package_xml.read_text(encoding="utf-8")
    root = ET.fromstring(text)
    keys = {(element.text or "").strip() for tag in RUN_TAGS for element in root.iter(tag)}
    return keys | set(PIP_COMMENT.findall(text))


def undeclared(package_root: Path) -> dict[str, str]:
    """``{import name: rosdep key}`` of what the package imports and its ``package.xml`` does
    not declare. ``package_root`` holds ``package.xml`` and the Python package of the same name."""
    package_xml = package_root / "package.xml"
    name = (ET.parse(package_xml).getroot().findtext("name") or "").strip()
    keys = declared(package_xml)
    imports = imported_modules(package_root / name, name)
    return {
        module: ROSDEP_KEYS.get(module, module)
        for module in imports
        if ROSDEP_KEYS.get(module, module) not in keys
    }


@pytest.mark.parametrize("package", PACKAGES)
@pytest.mark.slow
def test_package_xml_declares_every_import(package: str) -> None:
    root = REPO / package
    missing = undeclared(root)
    imports = imported_modules(root / package, package)
    detail = "; ".join(
        f"{key} (import {module} in {', '.join(sorted(imports[module]))})"
        for module, key in sorted(missing.items())
    )
    assert not missing, f"{package}/package.xml does not declare: {detail}"


@pytest.mark.parametrize("package", LAYERS)
def test_a_package_imports_no_package_above_it(package: str) -> None:
    """arash_dynamics imports neither of the others, arash_driver not arash_control (lazy imports
    count: a cycle at run time is a cycle), so each installs and runs with only those below."""
    above = set(LAYERS[LAYERS.index(package) + 1 :])
    imports = imported_modules(REPO / package / package, package)
    wrong = {name: sorted(imports[name]) for name in above & set(imports)}
    assert not wrong, f"{package} imports packages above it: {wrong}"


@pytest.mark.slow
def test_the_scan_sees_the_imports() -> None:
    # Not vacuous: what arash_control is known to import is found, and nothing of the stdlib.
    imports = imported_modules(REPO / "arash_control" / "arash_control", "arash_control")
    assert {
        "rclpy",
        "rosbags",
        "yaml",
        "numpy",
        "matplotlib",
        "std_srvs",
        "arash_dynamics",
    } <= set(imports)
    assert "session/bag_metadata.py" in imports["rosbags"]
    assert not {"os", "sys", "json", "__future__", "arash_control"} & set(imports)


def test_an_undeclared_import_is_found(tmp_path: Path) -> None:
    root = tmp_path / "demo_pkg"
    (root / "demo_pkg" / "sub").mkdir(parents=True)
    (root / "package.xml").write_text(
        '<?xml version="1.0"?>\n<package format="3">\n  <name>demo_pkg</name>\n'
        "  <exec_depend>rclpy</exec_depend>\n  <build_depend>python3-numpy</build_depend>\n"
        "  <!-- pip: rosbags -->\n</package>\n",
        encoding="utf-8",
    )
    (root / "demo_pkg" / "__init__.py").write_text(
        "import os\nfrom . import sub\nfrom demo_pkg.sub import mod\n", encoding="utf-8"
    )
    (root / "demo_pkg" / "sub" / "mod.py").write_text(
        "import rclpy.node\nfrom rosbags.typesys import Stores\n\n"
        "def plot():\n    import yaml\n    import numpy as np\n    from std_srvs.srv import Trigger\n",
        encoding="utf-8",
    )
    # numpy is only a build_depend: not there at run time.
    assert undeclared(root) == {
        "yaml": "python3-yaml",
        "numpy": "python3-numpy",
        "std_srvs": "std_srvs",
    }
    text = (root / "package.xml").read_text(encoding="utf-8")
    (root / "package.xml").write_text(
        text.replace(
            "</package>",
            "  <exec_depend>python3-yaml</exec_depend>\n  <depend>python3-numpy</depend>\n"
            "  <exec_depend>std_srvs</exec_depend>\n</package>",
        ),
        encoding="utf-8",
    )
    assert undeclared(root) == {}
