"""Rigid motions of points: rotation matrices from rotation vectors and back, angles, a turn
about a point, inverses. ``p -> R p + t`` throughout, metres and radians unless named.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Vector = np.ndarray | Sequence[float]


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees."""
    c = (float(np.trace(rotation)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def rodrigues(omega: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the rotation vector ``omega`` (axis * angle, rad)."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-15:
        return np.eye(3)
    k = np.asarray(omega, dtype=np.float64) / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    out: np.ndarray = np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)
    return out


def rigid_motion(rotation_deg: float, axis: Vector, translation_m: Vector,
                 center_m: Vector = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of a turn by ``rotation_deg`` about ``axis`` through ``center_m`` followed by
    a translation: ``p -> R (p - c) + c + translation``."""
    a = np.asarray(axis, dtype=np.float64)
    r = rodrigues(math.radians(rotation_deg) * a / np.linalg.norm(a))
    c = np.asarray(center_m, dtype=np.float64)
    return r, c - r @ c + np.asarray(translation_m, dtype=np.float64)


def invert(rotation: np.ndarray, translation_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of ``p -> R p + t``."""
    return rotation.T, -rotation.T @ translation_m


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle, rad) of a rotation matrix."""
    angle = math.radians(rotation_angle_deg(rot))
    if angle < 1e-12:
        return 0.5 * np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0],
                               rot[1, 0] - rot[0, 1]])
    w = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return angle * w / (2.0 * math.sin(angle))
