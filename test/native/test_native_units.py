"""The C++ unit tests of the native core's pure parts (arash_driver/native/test/: the board codec
against the spec's vectors, the CDR reader, the velocity filter and clock mapping, the rings, the
fault text's seqlock, a controller step and the loss law computed by hand), run as one pytest case
per C++ case.

The runner, ``arash_native_units``, is built by ros_ws/setup.sh into the venv's bin/ with the
layers it tests (rt, protocol, driver, control) and without rcl. The protocol vectors come from
docs/spec/protocol_vectors.json, handed over as plain text lines (the runner reads no JSON).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VECTORS = REPO / "docs" / "spec" / "protocol_vectors.json"


def _runner() -> Path:
    """The runner's path (the venv's bin/); fails the test when setup.sh did not build it."""
    found = Path(sys.prefix) / "bin" / "arash_native_units"
    if not found.exists():
        which = shutil.which("arash_native_units")
        if which is None:
            pytest.fail("arash_native_units not built: run ros_ws/setup.sh")
        found = Path(which)
    return found


def _vector_lines() -> list[str]:
    """docs/spec/protocol_vectors.json as the runner's text lines (test/protocol.cpp's format)."""
    vectors = json.loads(VECTORS.read_text())
    lines = []
    for vector in vectors["valid"]:
        f = vector["fields"]
        if vector["kind"] == "state":
            values = [
                f["seq"],
                f["tick_us"],
                *f["counts"],
                f["cmd_seq"],
                f["status"],
                f["buttons"],
                f["rx_errors"],
            ]
        else:
            values = [f["seq"], f["state_seq"], *f["dac"], f["flags"]]
        lines.append(" ".join([vector["kind"], *map(str, values), vector["hex"]]))
    lines += [f"invalid {vector['why']} {vector['hex']}" for vector in vectors["invalid"]]
    return lines


def _cases() -> list[str]:
    """The runner's case names, from a listing run (every case passes or fails on its own)."""
    try:
        runner = _runner()
    except pytest.fail.Exception:
        return ["(runner missing)"]
    out = subprocess.run(
        [str(runner), "--list"], capture_output=True, text=True, timeout=60, check=False
    )
    return [line.strip() for line in out.stdout.splitlines() if line.strip()] or [
        "(no cases listed)"
    ]


@pytest.fixture(scope="module")
def vectors_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("vectors") / "protocol_vectors.txt"
    path.write_text("\n".join(_vector_lines()) + "\n")
    return path


@pytest.mark.parametrize("case", _cases())
def test_native_unit_case(case: str, vectors_file: Path) -> None:
    """One C++ case: passes only when the runner reports it ok (a failed check prints the case,
    file, line and values)."""
    runner = _runner()
    out = subprocess.run(
        [str(runner), "--vectors", str(vectors_file), case],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    report = out.stdout + out.stderr
    assert out.returncode == 0, f"C++ case {case} failed:\n{report}"
    assert f"ok   {case}" in out.stdout, report


def test_runner_fails_on_a_failing_case(vectors_file: Path, tmp_path: Path) -> None:
    """The runner can fail: a vectors file with one wrong field makes the spec-vector case fail,
    naming it."""
    lines = vectors_file.read_text().splitlines()
    state = next(i for i, line in enumerate(lines) if line.startswith("state "))
    parts = lines[state].split()
    parts[1] = str(int(parts[1]) + 1)  # a seq the bytes do not carry
    lines[state] = " ".join(parts)
    broken = tmp_path / "broken.txt"
    broken.write_text("\n".join(lines) + "\n")
    out = subprocess.run(
        [str(_runner()), "--vectors", str(broken), "protocol_spec_vectors"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 1
    assert "FAIL protocol_spec_vectors" in out.stdout


ROS_SYMBOL = re.compile(r"\s[UTtDdBbRrWw]\s+(rcl|rmw|rcutils|rosidl)_\w+")


def _archives() -> dict[str, Path]:
    """The layers' static libraries of the newest build (arash_driver/build/<wheel tag>/)."""
    builds = sorted(
        (REPO / "arash_driver" / "build").glob("*/libarash_native_rt.a"),
        key=lambda p: p.stat().st_mtime,
    )
    if not builds:
        pytest.fail("no arash_driver/build/*/libarash_native_rt.a: run ros_ws/setup.sh")
    folder = builds[-1].parent
    return {layer: folder / f"libarash_native_{layer}.a" for layer in LAYERS + ("ros",)}


LAYERS = ("rt", "protocol", "driver", "control", "emulator")


def _ros_symbols(archive: Path) -> list[str]:
    """The rcl/rmw/rcutils/rosidl symbols that nm lists in `archive` (defined or needed)."""
    out = subprocess.run(
        ["nm", "-A", str(archive)], capture_output=True, text=True, timeout=60, check=True
    )
    return [line for line in out.stdout.splitlines() if ROS_SYMBOL.search(line)]


def test_the_real_time_layers_reference_no_ros_symbol() -> None:
    """rt, protocol, driver, control and emulator are built without ROS (native/README.md); the
    ros layer, read the same way, does reference rcl (so the check can see a reference)."""
    archives = _archives()
    for layer in LAYERS:
        assert _ros_symbols(archives[layer]) == [], f"{layer} references ROS symbols"
    assert any(" U rcl_publish" in line for line in _ros_symbols(archives["ros"]))


def test_the_unit_runner_needs_no_ros_library() -> None:
    """The runner links rt, protocol, driver and control: no rcl, rmw or rcutils among the shared
    libraries it needs (readelf's NEEDED entries)."""
    out = subprocess.run(
        ["readelf", "-d", str(_runner())], capture_output=True, text=True, timeout=60, check=True
    )
    needed = [line for line in out.stdout.splitlines() if "(NEEDED)" in line]
    assert needed, out.stdout
    assert not [line for line in needed if re.search(r"\[lib(rcl|rmw|rcutils|rosidl)", line)], (
        needed
    )
