"""A stand-in for PyKDL (orocos KDL's Python binding), for the CRTK Python client in
test/test_crtk_console.py only: PyKDL has no wheel for CPython 3.12 and is not available here.
It has the members the client's message conversions and examples use: ``Vector`` (indexing),
``Rotation.Quaternion`` / ``GetQuaternion`` and ``Frame(M, p)``. Not a KDL: a fake where the
real thing cannot run (say so wherever it is used)."""

from __future__ import annotations

import numpy as np

from arash_dynamics.crtk import quaternion_to_rotation, rotation_to_quaternion


class Vector:
    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 0.0):
        self._v = [float(x), float(y), float(z)]

    def __getitem__(self, index: int) -> float:
        return self._v[index]

    def __setitem__(self, index: int, value: float) -> None:
        self._v[index] = float(value)

    def __repr__(self) -> str:
        return f"[{self._v[0]:.6g}, {self._v[1]:.6g}, {self._v[2]:.6g}]"


class Rotation:
    def __init__(self, matrix=None):
        self._m = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)

    @staticmethod
    def Quaternion(x: float, y: float, z: float, w: float) -> "Rotation":  # noqa: N802 - KDL's name
        return Rotation(quaternion_to_rotation(x, y, z, w))

    def GetQuaternion(self) -> tuple[float, float, float, float]:  # noqa: N802 - KDL's name
        return rotation_to_quaternion(self._m)

    def __getitem__(self, index: tuple[int, int]) -> float:
        return float(self._m[index])

    def __repr__(self) -> str:
        return repr(self._m)


class Frame:
    def __init__(self, rotation: Rotation | None = None, position: Vector | None = None):
        self.M = rotation if rotation is not None else Rotation()
        self.p = position if position is not None else Vector()
