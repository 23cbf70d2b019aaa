"""Pose of square markers from their 4 image corners: IPPE (Collins and Bartoli 2014).

Infinitesimal Plane-based Pose Estimation (T. Collins, A. Bartoli, "Infinitesimal Plane-Based
Pose Estimation", IJCV 109(3), 2014, doi:10.1007/s11263-014-0725-5) for the special case of a
square of known side: the homography from the square to the (normalized) image is closed-form,
its Jacobian at the square's centre fixes the rotation up to the two-fold planar ambiguity (the
"flip"), and each rotation gives its translation by linear least squares; the pose of smaller
reprojection error wins. No iterations, no refinement: what ``cv2.solvePnP(...,
SOLVEPNP_IPPE_SQUARE)`` returns, computed in one compiled call for every marker of a frame
(tests/oracles/pnp.py checks it against OpenCV on random poses, flips included).

Conventions (OpenCV's): object corners (-h, h, 0), (h, h, 0), (h, -h, 0), (-h, -h, 0) in the
marker frame (:func:`imavctl.platform.camera.marker_object_points`), pixels with the pinhole
matrix K (no distortion, no skew), rvec the axis-angle vector of R_camera_marker, tvec its origin
in the camera frame (m).
"""

from __future__ import annotations

import math

import numpy as np

from imavctl.jit import njit, warmup

_FLOAT_EPS = 1.1920928955078125e-07  # FLT_EPSILON: the degeneracy limits OpenCV uses


@njit
def ippe_square(object_points, image_points, camera_matrix, out):
    """Pose of each square marker from its corners; one call per frame.

    Parameters
    ----------
    object_points : (M, 4, 3) float64
        Each marker's corners in its own frame (m), OpenCV's IPPE-square order.
    image_points : (M, 4, 2) float64
        The detected corners (px), same order.
    camera_matrix : (3, 3) float64
        Pinhole K (fx, fy, cx, cy; no skew).
    out : (M, 2, 3, 1) float64
        Written: ``out[m, 0]`` the rvec, ``out[m, 1]`` the tvec (m) of marker m.

    Returns
    -------
    (M,) bool
        False where the corners are degenerate (no pose; ``out[m]`` undefined).
    """
    n = object_points.shape[0]
    ok = np.zeros(n, dtype=np.bool_)
    fx_inv, fy_inv = 1.0 / camera_matrix[0, 0], 1.0 / camera_matrix[1, 1]
    cx, cy = camera_matrix[0, 2], camera_matrix[1, 2]
    u = np.empty(4)
    v = np.empty(4)
    rv = np.empty((3, 3))
    cols = np.empty((2, 3, 3))  # the two candidate rotations' columns before R_v
    rots = np.empty((2, 3, 3))
    trans = np.empty((2, 3))
    polar = np.empty((3, 3))
    for m in range(n):
        obj = object_points[m]
        for i in range(4):  # normalized image coordinates (K^-1 x)
            u[i] = (image_points[m, i, 0] - cx) * fx_inv
            v[i] = (image_points[m, i, 1] - cy) * fy_inv
        dx, dy = obj[1, 0] - obj[0, 0], obj[1, 1] - obj[0, 1]
        half = math.sqrt(dx * dx + dy * dy) / 2.0

        # 1. Homography H (H22 = 1) from the square's plane to the normalized image: the square
        # (0,0),(1,0),(1,1),(0,1) onto the quadrilateral (Heckbert's closed form), composed
        # with (X, Y) -> ((X + h) / 2h, (h - Y) / 2h), which takes corner k to square corner k.
        sx = u[0] - u[1] + u[2] - u[3]
        sy = v[0] - v[1] + v[2] - v[3]
        dx1, dx2, dy1, dy2 = u[1] - u[2], u[3] - u[2], v[1] - v[2], v[3] - v[2]
        den = dx1 * dy2 - dx2 * dy1
        if abs(den) < 1e-12:
            continue
        g = (sx * dy2 - dx2 * sy) / den
        k = (dx1 * sy - sx * dy1) / den
        a, b, c = u[1] - u[0] + g * u[1], u[3] - u[0] + k * u[3], u[0]
        d, e, f = v[1] - v[0] + g * v[1], v[3] - v[0] + k * v[3], v[0]
        s = 1.0 / (2.0 * half)
        h00, h01, h02 = a * s, -b * s, 0.5 * (a + b) + c
        h10, h11, h12 = d * s, -e * s, 0.5 * (d + e) + f
        h20, h21, h22 = g * s, -k * s, 0.5 * (g + k) + 1.0
        h00, h01, h02, h10, h11, h12 = (
            h00 / h22,
            h01 / h22,
            h02 / h22,
            h10 / h22,
            h11 / h22,
            h12 / h22,
        )
        h20, h21 = h20 / h22, h21 / h22

        # 2. The Jacobian J of the homography at the centre, and the centre's image (p, q).
        j00, j01 = h00 - h20 * h02, h01 - h21 * h02
        j10, j11 = h10 - h20 * h12, h11 - h21 * h12
        p, q = h02, h12

        # 3. R_v: the smallest rotation taking the optical axis to the centre's ray (p, q, 1).
        norm = math.sqrt(p * p + q * q + 1.0)
        ax, ay, az = p / norm, q / norm, 1.0 / norm
        w = 1.0 / (1.0 + az)
        rv[0, 0], rv[0, 1], rv[0, 2] = 1.0 - ax * ax * w, -ax * ay * w, ax
        rv[1, 0], rv[1, 1], rv[1, 2] = -ax * ay * w, 1.0 - ay * ay * w, ay
        rv[2, 0], rv[2, 1], rv[2, 2] = -ax, -ay, 1.0 - (ax * ax + ay * ay) * w

        # 4. A = B^-1 J with B = [I | -(p, q)] R_v[:, :2]; its largest singular value gamma
        # scales the 2x2 block of the rotation in the R_v frame; the third row is fixed up to
        # a sign: the two solutions of the planar ambiguity.
        b00, b01 = rv[0, 0] - p * rv[2, 0], rv[0, 1] - p * rv[2, 1]
        b10, b11 = rv[1, 0] - q * rv[2, 0], rv[1, 1] - q * rv[2, 1]
        det_b = b00 * b11 - b01 * b10
        if det_b == 0.0:
            continue
        a00 = (b11 * j00 - b01 * j10) / det_b
        a01 = (b11 * j01 - b01 * j11) / det_b
        a10 = (-b10 * j00 + b00 * j10) / det_b
        a11 = (-b10 * j01 + b00 * j11) / det_b
        t00 = a00 * a00 + a01 * a01
        t01 = a00 * a10 + a01 * a11
        t11 = a10 * a10 + a11 * a11
        gamma = math.sqrt(0.5 * (t00 + t11 + math.sqrt((t00 - t11) ** 2 + 4.0 * t01 * t01)))
        if gamma < _FLOAT_EPS:
            continue
        r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
        c0 = math.sqrt(max(1.0 - r00 * r00 - r10 * r10, 0.0))
        c1 = math.sqrt(max(1.0 - r01 * r01 - r11 * r11, 0.0))
        if -r00 * r01 - r10 * r11 < 0.0:  # the two columns orthogonal
            c1 = -c1
        for sol in range(2):
            sign = 1.0 if sol == 0 else -1.0
            z0, z1 = sign * c0, sign * c1
            cols[sol, 0, 0], cols[sol, 1, 0], cols[sol, 2, 0] = r00, r10, z0
            cols[sol, 0, 1], cols[sol, 1, 1], cols[sol, 2, 1] = r01, r11, z1
            cols[sol, 0, 2] = r10 * z1 - z0 * r11  # first column x second
            cols[sol, 1, 2] = z0 * r01 - r00 * z1
            cols[sol, 2, 2] = r00 * r11 - r01 * r10
            for i in range(3):
                for jj in range(3):
                    rots[sol, i, jj] = (
                        cols[sol, 0, jj] * rv[i, 0]
                        + cols[sol, 1, jj] * rv[i, 1]
                        + cols[sol, 2, jj] * rv[i, 2]
                    )

        # 5. Translation of each rotation: least squares of x_i (r3 . P_i + tz) = r1 . P_i + tx
        # (and y), over the normal equations of [I2 | -x_i] t = x_i (r3 . P_i) - (r1, r2) . P_i.
        best, best_err = 0, np.float32(0.0)
        for sol in range(2):
            r = rots[sol]
            m02 = m12 = m22 = 0.0
            y0 = y1 = y2 = 0.0
            for i in range(4):
                px, py = obj[i, 0], obj[i, 1]
                rx = r[0, 0] * px + r[0, 1] * py
                ry = r[1, 0] * px + r[1, 1] * py
                rz = r[2, 0] * px + r[2, 1] * py
                m02 -= u[i]
                m12 -= v[i]
                m22 += u[i] * u[i] + v[i] * v[i]
                bx, by = u[i] * rz - rx, v[i] * rz - ry
                y0 += bx
                y1 += by
                y2 -= u[i] * bx + v[i] * by
            # [[4, 0, m02], [0, 4, m12], [m02, m12, m22]] t = y, by its adjugate
            det = 4.0 * 4.0 * m22 - 4.0 * m12 * m12 - m02 * 4.0 * m02
            trans[sol, 0] = (
                (4.0 * m22 - m12 * m12) * y0 + (m02 * m12) * y1 + (-m02 * 4.0) * y2
            ) / det
            trans[sol, 1] = (
                (m12 * m02) * y0 + (4.0 * m22 - m02 * m02) * y1 + (-4.0 * m12) * y2
            ) / det
            trans[sol, 2] = ((-4.0 * m02) * y0 + (-4.0 * m12) * y1 + 16.0 * y2) / det

            # 6. Reprojection error (normalized image, single precision as OpenCV compares).
            err = np.float32(0.0)
            for i in range(4):
                px, py, pz = obj[i, 0], obj[i, 1], obj[i, 2]
                xc = r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + trans[sol, 0]
                yc = r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + trans[sol, 1]
                zc = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + trans[sol, 2]
                ex = np.float32(xc / zc - u[i])
                ey = np.float32(yc / zc - v[i])
                err += ex * ex + ey * ey
            err = np.sqrt(err / np.float32(8.0))  # RMS over the 8 coordinates
            if sol == 0 or not (best_err < err):  # ties: the second, as OpenCV
                best, best_err = sol, err

        # 7. rvec of the winner: R made exactly orthonormal (its polar factor, as cv::Rodrigues
        # does with an SVD: near a half turn the skew part is small and any departure from
        # orthonormality would show), the vector from the skew part, or near a half turn (where
        # that vanishes) from the symmetric part; and tvec.
        r = rots[best].copy()
        for _ in range(3):  # Newton for the polar factor: R <- (R + R^-T) / 2 (cofactors / det)
            c00 = r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1]
            c01 = r[1, 2] * r[2, 0] - r[1, 0] * r[2, 2]
            c02 = r[1, 0] * r[2, 1] - r[1, 1] * r[2, 0]
            c10 = r[0, 2] * r[2, 1] - r[0, 1] * r[2, 2]
            c11 = r[0, 0] * r[2, 2] - r[0, 2] * r[2, 0]
            c12 = r[0, 1] * r[2, 0] - r[0, 0] * r[2, 1]
            c20 = r[0, 1] * r[1, 2] - r[0, 2] * r[1, 1]
            c21 = r[0, 2] * r[1, 0] - r[0, 0] * r[1, 2]
            c22 = r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0]
            det = r[0, 0] * c00 + r[0, 1] * c01 + r[0, 2] * c02
            polar[0, 0], polar[0, 1], polar[0, 2] = c00 / det, c01 / det, c02 / det
            polar[1, 0], polar[1, 1], polar[1, 2] = c10 / det, c11 / det, c12 / det
            polar[2, 0], polar[2, 1], polar[2, 2] = c20 / det, c21 / det, c22 / det
            for i in range(3):
                for jj in range(3):
                    r[i, jj] = 0.5 * (r[i, jj] + polar[i, jj])
        wx, wy, wz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
        sx, sy, sz = wx, wy, wz
        sin_angle = math.sqrt((wx * wx + wy * wy + wz * wz) * 0.25)
        cos_angle = min(max((r[0, 0] + r[1, 1] + r[2, 2] - 1.0) * 0.5, -1.0), 1.0)
        angle = math.acos(cos_angle)
        if sin_angle < 1e-5:
            if cos_angle > 0.0:
                wx = wy = wz = 0.0
            else:
                # R = c I + (1 - c) n n^T + sin [n]x: the axis from the symmetric part (its
                # largest component from the diagonal, the others from the off-diagonal sums)
                one_c = 1.0 - cos_angle
                d0, d1, d2 = r[0, 0] - cos_angle, r[1, 1] - cos_angle, r[2, 2] - cos_angle
                if d0 >= d1 and d0 >= d2:
                    wx = math.sqrt(max(d0 / one_c, 0.0))
                    wy = (r[0, 1] + r[1, 0]) * 0.5 / (one_c * wx)
                    wz = (r[0, 2] + r[2, 0]) * 0.5 / (one_c * wx)
                elif d1 >= d2:
                    wy = math.sqrt(max(d1 / one_c, 0.0))
                    wx = (r[0, 1] + r[1, 0]) * 0.5 / (one_c * wy)
                    wz = (r[1, 2] + r[2, 1]) * 0.5 / (one_c * wy)
                else:
                    wz = math.sqrt(max(d2 / one_c, 0.0))
                    wx = (r[0, 2] + r[2, 0]) * 0.5 / (one_c * wz)
                    wy = (r[1, 2] + r[2, 1]) * 0.5 / (one_c * wz)
                # the symmetric part fixes the axis up to its sign; the small skew part (2 sin
                # times the axis) still has the right one: a turn of pi - d, not of pi + d
                if wx * sx + wy * sy + wz * sz < 0.0:
                    wx, wy, wz = -wx, -wy, -wz
                scale = angle / math.sqrt(wx * wx + wy * wy + wz * wz)
                wx, wy, wz = wx * scale, wy * scale, wz * scale
        else:
            scale = 1.0 / (2.0 * sin_angle) * angle
            wx, wy, wz = wx * scale, wy * scale, wz * scale
        out[m, 0, 0, 0], out[m, 0, 1, 0], out[m, 0, 2, 0] = wx, wy, wz
        for i in range(3):
            out[m, 1, i, 0] = trans[best, i]
        ok[m] = True
    return ok


@warmup
def _warm() -> None:
    h = 0.1
    obj = np.array([[[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]]])
    img = np.array([[[300.0, 200.0], [340.0, 200.0], [340.0, 240.0], [300.0, 240.0]]])
    k = np.array([[560.0, 0.0, 320.0], [0.0, 560.0, 180.0], [0.0, 0.0, 1.0]])
    ippe_square(obj, img, k, np.empty((1, 2, 3, 1)))
