#!/usr/bin/env bash
# Regenerate the fixture bags of test/data/bags/ by recording the console on the emulator.
# Usage: ros_ws/make_fixture_bags.sh [--samples N] [--out DIR]     (default 1500, test/data/bags)
#
# It starts, as processes in one namespace (/arash) with their own ROS_DOMAIN_ID and localhost
# discovery: the recorder, the controller (mode track, trajectory tracking, IDC, cad model) and
# the dynamics node, then the emulator (lock-step, so that a loaded machine cannot break the link)
# and the driver; waits for the graph, enables the console (driver's `enable` service), records
# N measured_js samples enabled (N ms of emulated time: the size does not depend on the machine's
# speed), disables, stops the nodes (controller, driver, dynamics, emulator) and
# finally the recorder. The bag is written as test/data/bags/console_track/ (mcap); a previous
# one is replaced only when the new recording succeeded. Logs go to a temporary folder (printed).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 101) + 110 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
samples=1500
out="$repo/test/data/bags"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --samples) samples="${2:?--samples needs a number}"; shift 2 ;;
    --out) out="${2:?--out needs a folder}"; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "make_fixture_bags.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
cd "$repo/ros_ws"   # not the repository root: it would shadow the installed packages
exec python -P - "$samples" "$out" <<'PY'
import shutil
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from arash_control.session.bag_reader import bag_info
from arash_control.session.tools.bag_benchmark import Processes, call_trigger
from arash_dynamics.ros_common import STREAM_QOS

samples, out = int(sys.argv[1]), Path(sys.argv[2])
NS = "/arash"
work = Path(tempfile.mkdtemp(prefix="arash-fixture-"))
bag = work / "console_track"
py = [sys.executable, "-P", "-m"]
ros = ["--ros-args", "-r", f"__ns:={NS}"]


def say(text: str) -> None:
    print(f"make_fixture_bags: {text}", file=sys.stderr, flush=True)


code = 0
rclpy.init()
node = rclpy.create_node("make_fixture_bags")
with Processes(work) as processes:
    try:
        processes.start("recorder", py + ["arash_control.session.bag_recorder", "--output", str(bag), "--ns", NS, "--trainee", "fixture",
                                          "--trainer", "make_fixture_bags.sh",
                                          "--note", f"emulated console (lock-step), track/tracking, {samples} samples enabled"])
        processes.wait_log("recorder", "RECORDER READY", 60)
        # Controller and dynamics node first (slow to start; they wait for samples), the emulator
        # and the driver then: few idle samples before the console is enabled.
        processes.start("controller", py + ["arash_control.controller_node"] + ros + ["-p", "mode:=track", "-p", "trajectory:=tracking"])
        processes.start("dynamics", py + ["arash_dynamics.dynamics_node"] + ros)
        processes.wait_log("recorder", "controller configuration fetched", 60)
        # Lock-step: the emulated world waits for each answer, so a loaded machine cannot break
        # the link and every sample gets its command (a deterministic fixture).
        processes.start("emulator", py + ["arash_driver.emulator", "--port", "0", "--lockstep"])
        port = processes.wait_log("emulator", "EMULATOR READY", 60).split("EMULATOR READY port=")[1].split()[0]
        # link_timeout: the driver counts it in wall time; on a loaded machine a slow controller
        # answer in lock-step can exceed the default 0.1 s and fault the link.
        processes.start("driver", py + ["arash_driver.driver_node"] + ros
                        + ["-p", f"board_port:={port}", "-p", "lockstep:=true", "-p", "link_timeout:=5.0"])
        # Idle lock-step runs at several kHz: discover the enable service first, then enable as
        # soon as the recorder hears the driver, so that the idle part of the bag stays short.
        enable = node.create_client(Trigger, f"{NS}/enable")
        if not enable.wait_for_service(timeout_sec=60.0):
            raise RuntimeError(f"{NS}/enable not available")
        processes.wait_log("recorder", f"subscribed {NS}/measured_js", 60)
        processes.wait_log("recorder", f"subscribed {NS}/operating_state", 60)
        say(f"enable: {call_trigger(node, f'{NS}/enable', client=enable)}")
        processes.wait_log("recorder", f"subscribed {NS}/servo_jf", 30)
        seen = []
        node.create_subscription(JointState, f"{NS}/measured_js", lambda msg: seen.append(1), STREAM_QOS)
        deadline = time.monotonic() + 300
        while len(seen) < samples and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        if len(seen) < samples:
            raise RuntimeError(f"only {len(seen)} of {samples} samples in 300 s")
        say(f"disable: {call_trigger(node, f'{NS}/disable')}")
        time.sleep(0.2)
    except (RuntimeError, IndexError) as exc:
        say(f"ERROR: {exc}")
        code = 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for name in ("controller", "driver", "dynamics", "emulator"):
            if name in processes.children:
                say(f"{name} exited with {processes.stop(name)}")
        say(f"recorder exited with {processes.stop('recorder', 120.0)}")
if code == 0:
    info = bag_info(bag)
    say(f"recorded {info.message_count} messages, {info.duration_ns / 1e9:.2f} s: "
        + ", ".join(f"{t} {s.count}" for t, s in sorted(info.topics.items())))
    if info.topics.get(f"{NS}/servo_jf") is None:
        say("ERROR: no servo_jf was recorded")
        code = 1
if code == 0:
    target = out / bag.name
    out.mkdir(parents=True, exist_ok=True)
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(bag, target)
    size = sum(f.stat().st_size for f in target.iterdir())
    say(f"wrote {target} ({size / 1e6:.2f} MB); logs in {work}")
else:
    say(f"nothing replaced; logs in {work}")
sys.exit(code)
PY
