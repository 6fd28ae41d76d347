"""ament_python package arash_dynamics (also pip-installable in editable mode)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "arash_dynamics"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # The repository's config/ is the single source of truth; a colcon install carries a copy.
        (f"share/{PACKAGE}/config", glob("../config/*.yaml") + glob("../config/*.urdf")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="arash-console developers",
    maintainer_email="arash-console@example.org",
    description="Kinematics and Pinocchio dynamics of the ARASH:ASiST console, and a node that serves them.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dynamics_node = arash_dynamics.dynamics_node:main",
            "validation_report = arash_dynamics.validation:main",
            "generate_urdf = arash_dynamics.urdf:main",
            "state_publisher = arash_dynamics.state_publisher_node:main",
        ],
    },
)
