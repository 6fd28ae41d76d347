"""ament_python package arash_driver (also pip-installable in editable mode)."""

from setuptools import find_packages, setup

PACKAGE = "arash_driver"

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
    description="UDP protocol of the ARASH:ASiST board, the driver node, and the emulated console.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "driver_node = arash_driver.driver_node:main",
            "emulator = arash_driver.emulator:main",
        ],
    },
)
