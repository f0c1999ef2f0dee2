"""Error computation against an independent construction of known errors."""

import numpy as np
from scipy.spatial.transform import Rotation

from gridvision.core import conventions as cv
from gridvision.motion.evaluate import error_stats, rotation_errors_deg


def test_known_errors_per_axis():
    R_true = Rotation.random(50, random_state=1).as_matrix()
    d = np.deg2rad([0.01, -0.02, 0.03])
    R_est = cv.matrix_from_rotvec(np.tile(d, (50, 1))) @ R_true  # stator-frame error
    e = rotation_errors_deg(R_est, R_true)
    assert np.allclose(e[:, 1:], [0.01, 0.02, 0.03], atol=1e-9)
    assert np.allclose(e[:, 0], np.linalg.norm([0.01, 0.02, 0.03]), atol=1e-9)
    s = error_stats(e)
    assert np.allclose(s["max"][1:], [0.01, 0.02, 0.03]) and np.allclose(s["rms"][1:], [0.01, 0.02, 0.03])


def test_modulo_spin_symmetry_and_missing():
    R_true = Rotation.random(5, random_state=2).as_matrix()
    R_est = R_true @ cv.matrix_from_rotvec([np.deg2rad(15.0), 0, 0])  # 3 x 5 deg about the shaft
    assert np.allclose(rotation_errors_deg(R_est, R_true)[:, 0], 15.0)
    assert np.allclose(rotation_errors_deg(R_est, R_true, 5.0)[:, 0], 0.0, atol=1e-9)
    R_est[2] = np.nan
    e = rotation_errors_deg(R_est, R_true, 5.0)
    assert np.isnan(e[2]).all() and np.isfinite(e[[0, 1, 3, 4]]).all()
