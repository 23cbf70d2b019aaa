"""Textbook corner model of the geometric sensor (an oracle for tests, never production).

Written from sim/realism.py's CornerModel docstring with 4x4 transforms and its own numpy
methods: the camera is at T_world_body T_body_camera; for each visible marker r is the
camera-to-centre distance and cos(theta) = -(centre - camera) . normal / r; every corner moves
bias_px(r) along the unit vector to the mean of its marker's four corners, then adds
sigma_px(r, cos theta) times its standard normal.
"""

from __future__ import annotations

import numpy as np

from imavctl.geometry import pose_to_matrix
from imavctl.sim.realism import CornerModel


def detected_corners(
    model: CornerModel,
    drone_pose: np.ndarray,
    t_body_camera: np.ndarray,
    corners: np.ndarray,
    centres: np.ndarray,
    normals: np.ndarray,
    z: np.ndarray,
) -> np.ndarray:
    camera = (pose_to_matrix(np.asarray(drone_pose, dtype=float)) @ t_body_camera)[:3, 3]
    out = np.empty_like(corners)
    for k in range(len(corners)):
        ray = centres[k] - camera
        r = float(np.linalg.norm(ray))
        cos_f = -float(ray @ normals[k]) / r
        sigma = float(model.sigma_px(r, cos_f))
        bias = float(model.bias_px(r))
        centre = corners[k].mean(axis=0)
        for j in range(4):
            toward = centre - corners[k, j]
            out[k, j] = corners[k, j] + bias * toward / np.linalg.norm(toward) + sigma * z[k, j]
    return out
