"""A structured-light depth sensor's errors, applied to ray-cast frames (Kinect-like by default).

Axial noise sigma(z) = 1.2 mm + 1.9 mm (z - 0.4 m)^2 (Nguyen, Izadi and Lovell 2012, Kinect v1),
holes along depth discontinuities (the projector's shadow and the mixed pixels at silhouettes), random
dropouts, quantisation to the layout's depth unit, and a pose error per frame (the tracker's drift).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, maximum_filter, minimum_filter


@dataclass(frozen=True)
class SensorModel:
    noise_base_m: float = 0.0012
    noise_quadratic_m: float = 0.0019  # per (z - 0.4 m)^2
    discontinuity: float = 0.04  # a 3x3 depth range above this share of z marks a discontinuity
    hole_px: int = 1  # pixels invalidated on each side of a discontinuity
    dropout: float = 0.02  # share of the remaining pixels lost at random
    quantum_m: float = 0.001  # the layout's depth unit (7-Scenes: millimetres)
    pose_translation_m: float = 0.01  # RMS length of each frame's position error
    pose_rotation_deg: float = 0.5  # RMS angle of each frame's orientation error

    def sigma(self, z: np.ndarray) -> np.ndarray:
        return self.noise_base_m + self.noise_quadratic_m * (z - 0.4) ** 2

    def corrupt_depth(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Ideal depth (metres, 0 = no hit) -> what the sensor reports."""
        valid = depth > 0
        far = np.where(valid, depth, np.inf)
        spread = maximum_filter(np.where(valid, depth, 0.0), size=3) - minimum_filter(far, size=3)
        edge = valid & (spread > self.discontinuity * depth)
        if self.hole_px > 1:
            edge = binary_dilation(edge, iterations=self.hole_px - 1)
        keep = valid & ~edge & (rng.random(depth.shape) >= self.dropout)
        noisy = depth + rng.normal(size=depth.shape) * self.sigma(depth)
        noisy = np.rint(noisy / self.quantum_m) * self.quantum_m
        return np.where(keep & (noisy > 0), noisy, 0.0).astype(np.float32)

    def perturb_pose(self, world_T_camera: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The pose a tracker would report: the true one moved by a small random rigid motion."""
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.radians(self.pose_rotation_deg) * rng.normal()
        skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = np.eye(3) + math.sin(angle) * skew + (1 - math.cos(angle)) * skew @ skew
        error = np.eye(4)
        error[:3, :3] = rotation
        error[:3, 3] = rng.normal(size=3) * self.pose_translation_m / math.sqrt(3)
        return world_T_camera @ error
