"""pytest configuration: make test/support.py importable, register markers."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_configure(config):
    config.addinivalue_line("markers", "ros: uses real DDS (rclpy) with the run's own ROS_DOMAIN_ID")
    config.addinivalue_line("markers", "slow: takes more than a few seconds")
