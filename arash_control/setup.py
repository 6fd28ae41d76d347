"""ament_python package arash_control (also pip-installable in editable mode)."""

from setuptools import find_packages, setup

PACKAGE = "arash_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="arash-console developers",
    maintainer_email="arash-console@example.org",
    description="Controllers and trajectories of the ARASH:ASiST console.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller_node = arash_control.controller_node:main",
            "console_node = arash_control.console_node:main",
        ],
    },
)
