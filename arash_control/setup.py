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
    # Run-time dependencies are package.xml's (rosdep keys; rosbags is pip-only, pinned in
    # ros_ws/requirements.txt), checked against the imports by test/integration/test_package_dependencies.py.
    # Not repeated here: console scripts that setuptools writes with pkg_resources check
    # install_requires at start-up, so a missing pip distribution would stop every entry point
    # (controller_node too), not only the code that imports it.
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
            # the session tools (ros_ws/record.sh, play.sh, report.sh, recover_bag.sh)
            "bag_recorder = arash_control.session.bag_recorder:main",
            "bag_player = arash_control.session.bag_player:main",
            "session_report = arash_control.session.session_report:main",
            "recover_bag = arash_control.session.bag_recovery:main_recover",
            "foxglove_bridge = arash_control.foxglove_bridge:main",
        ],
    },
)
