"""The rig term of the protection level (issue 19, gridvision.encoder.protection / gridvision.rig.uncertainty)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gridvision.core.config import ConfigError
from gridvision.core.conventions import log_so3
from gridvision.encoder import judge, solvers
from gridvision.encoder.protection import RigModel, rig_covariance, rig_model
from gridvision.encoder.tracking import RecoverConfig, Tracker, observations
from gridvision.rig import load_rig, preset, rig_from_mapping, rig_to_toml
from gridvision.rig.uncertainty import EXACT, WORKSHOP, UncertaintySpec
from gridvision.tools import hostile

ZERO = dict(
    principal_point_px=0.0,
    focal_length_rel=0.0,
    mount_rotation_deg=0.0,
    mount_offset_mm=0.0,
    radius_mm=0.0,
    grid_line_mm=0.0,
)


def _frames(n=4, seed=2):
    dual = hostile._base()
    traj = hostile._motion(n, 20.0, seed=seed)
    return dual, traj, hostile._render(dual, traj.R_stator_from_rotor)


# --------------------------------------------------------------------------- the rig file


def test_presets_and_renders_are_exact_hand_written_rigs_get_workshop_tolerances(tmp_path):
    for name in ("patent-dual", "patent-single", "patent-dual-misbuilt"):
        assert preset(name).uncertainty.exact
        assert rig_model(preset(name)) is None
    p = tmp_path / "mine.toml"
    p.write_text("[[sensor]]\nname = 'Q1'\n")
    rig = load_rig(p)
    assert rig.uncertainty == WORKSHOP and not rig.uncertainty.exact
    # the written rig reads back the same, exact or not
    for r in (rig, preset("patent-dual")):
        back = tmp_path / "back.toml"
        back.write_text(rig_to_toml(r))
        assert load_rig(back) == r


def test_covariance_round_trips_and_replaces_the_scalar_sigmas(tmp_path):
    rig = preset("patent-dual")
    c = np.array([[4.0, 1.0], [1.0, 9.0]])
    unc = UncertaintySpec(parameters=("Q1.cx", "Q2.rot_y"), covariance=tuple(map(tuple, c)))
    r2 = dataclasses.replace(rig, uncertainty=unc)
    p = tmp_path / "cal.toml"
    p.write_text(rig_to_toml(r2))
    back = load_rig(p)
    assert back.uncertainty.parameters == ("Q1.cx", "Q2.rot_y")
    cov, stator = rig_covariance(back)
    i, j = 0 * 15 + 8, 1 * 15 + 1
    assert cov[i, i] == 4.0 and cov[j, j] == 9.0 and cov[i, j] == 1.0
    # the other parameters keep their workshop sigma (independent computation: 0.5 deg, 5 px)
    assert cov[1, 1] == pytest.approx(0.25) and cov[9, 9] == pytest.approx(25.0)
    assert cov[i, 9] == 0.0 and np.all(stator == 0.0)


@pytest.mark.parametrize(
    "table, words",
    [
        ("parameters = ['Q1.cx']\ncovariance = [[1.0, 0.0]]", "1 x 1"),
        ("parameters = ['Q1.cz']\ncovariance = [[1.0]]", "SENSOR.PARAM"),
        ("parameters = ['Q9.cx']\ncovariance = [[1.0]]", "names no sensor"),
        ("parameters = ['Q1.cx', 'Q1.cy']\ncovariance = [[1.0, 0.0], [2.0, 1.0]]", "not symmetric"),
        ("parameters = ['Q1.cx', 'Q1.cy']\ncovariance = [[1.0, 2.0], [2.0, 1.0]]", "positive semi-definite"),
        ("exact = true\nparameters = ['Q1.cx']\ncovariance = [[1.0]]", "contradicts"),
        ("principal_point_px = -1.0", "out of range"),
        ("exact = 1", "true or false"),
    ],
)
def test_bad_uncertainty_tables_are_refused_naming_the_file(tmp_path, table, words):
    p = tmp_path / "bad.toml"
    p.write_text(f"[[sensor]]\nname = 'Q1'\n\n[uncertainty]\n{table}\n")
    with pytest.raises(ConfigError) as e:
        load_rig(p)
    assert str(p) in str(e.value) and words in str(e.value)


# --------------------------------------------------------------------------- the Jacobian


def _perturbed_refit(rig, lines, R, inlier, new_rig):
    """Independent computation: the pose the solver gives when the same pixels are read through
    ``new_rig`` (its cameras turn the pixels into other sphere directions)."""
    cams = {c.spec.name: c for c in new_rig.cameras}
    moved = {}
    for name, (_, lp) in lines.items():
        p, _ = cams[name].intersect_sphere(lp.uv_px)
        moved[name] = (cams[name], dataclasses.replace(lp, d_stator=p / new_rig.radius_mm))
    obs = observations(moved, new_rig)
    fit = solvers.fit_rotation(R, obs, new_rig.grid, new_rig.radius_mm, outlier_px=1e9, huber_px=1e9)
    return fit.R_stator_from_rotor


def test_pose_sensitivity_matches_a_refit_through_the_changed_camera():
    """M d_theta (the rig term's linearisation) against the solver re-run with the rig changed by
    d_theta: the same pixels through other cameras, another radius, another grid spacing."""
    dual, traj, frames = _frames(1)
    tr = Tracker(dual, RecoverConfig(window="full"), init_R=traj.R_stator_from_rotor[0])
    from gridvision.rig.window import Window

    fs = {c.name: (frames[0][c.name], Window.full(c.width_px, c.height_px)) for c in dual.cameras}
    cand = tr._solve_lsq(fs, traj.R_stator_from_rotor[0], {n: 3.0 for n in fs}, tracking=False)
    assert cand.solved
    R, lines = cand.est.R_stator_from_rotor, cand.lines
    inl = np.ones(sum(len(lp) for _, lp in lines.values()), bool)
    base = _perturbed_refit(dual, lines, R, inl, dual)  # the same solver without the Huber cut
    model = RigModel(dataclasses.replace(dual, uncertainty=WORKSHOP))
    M = model.sensitivity(base, lines, inl)
    s1 = dual.sensors[0]
    cam1 = dual.cameras[0]
    changes = [
        (8, 0.5, dataclasses.replace(s1, principal_point_px=(cam1.cx_px + 0.5, cam1.cy_px))),
        (1, 0.2, dataclasses.replace(s1, mount_rotation_deg=(0.0, 0.2, 0.0))),
        (5, 0.3, dataclasses.replace(s1, mount_offset_mm=(0.0, 0.0, 0.3))),
        (6, 5.0, dataclasses.replace(s1, focal_px=(cam1.fx_px + 5.0, cam1.fy_px))),
    ]
    checked = 0
    for col, delta, spec in changes:
        new = dataclasses.replace(dual, sensors=(spec, *dual.sensors[1:]))
        w_true = log_so3(base.T @ _perturbed_refit(dual, lines, base, inl, new))
        w_pred = M[:, col] * delta
        assert np.linalg.norm(w_true) > 1e-5
        assert np.linalg.norm(w_pred - w_true) < 0.05 * np.linalg.norm(w_true), (col, w_pred, w_true)
        checked += 1
    # the sphere radius (column n_s * 15: a bigger ball, the cameras where they were, so their
    # working distance shrinks)
    n0 = len(dual.sensors) * 15
    bigger = dataclasses.replace(
        dual,
        radius_mm=dual.radius_mm + 0.5,
        sensors=tuple(dataclasses.replace(s, working_distance_mm=s.working_distance_mm - 0.5) for s in dual.sensors),
    )
    w_true = log_so3(base.T @ _perturbed_refit(dual, lines, base, inl, bigger))
    assert np.linalg.norm(M[:, n0] * 0.5 - w_true) < 0.05 * np.linalg.norm(w_true) + 1e-8, (M[:, n0] * 0.5, w_true)
    # one printed line 0.05 mm off towards larger alpha: its points' images move there
    M2, ML = model.sensitivity(base, lines, inl, with_lines=True)
    assert np.allclose(M2, M)
    fam0 = np.concatenate([lp.family for _, lp in lines.values()])
    idx0 = np.concatenate([lp.index for _, lp in lines.values()])
    k0 = int(np.bincount(idx0[fam0 == 0]).argmax())
    keys = np.unique(fam0 * 100000 + idx0)
    e_mm = 0.05
    moved = {}
    for name, (cam, lp) in lines.items():
        sel = (lp.family == 0) & (lp.index == k0)
        d = cam.intersect_sphere(lp.uv_px[sel])[0] @ base  # rotor frame, mm
        a = np.arctan2(np.hypot(d[:, 1], d[:, 2]), d[:, 0]) + e_mm / dual.radius_mm
        b = np.arctan2(d[:, 2], d[:, 1])
        d2 = dual.radius_mm * np.stack([np.cos(a), np.sin(a) * np.cos(b), np.sin(a) * np.sin(b)], -1)
        uv = lp.uv_px.copy()
        uv[sel] = cam.project(d2 @ base.T)[0]
        moved[name] = (cam, dataclasses.replace(lp, uv_px=uv))
    w_true = log_so3(base.T @ _perturbed_refit(dual, moved, base, inl, dual))
    w_pred = ML[:, int(np.flatnonzero(keys == k0)[0])] * e_mm
    assert np.linalg.norm(w_true) > 1e-6
    assert np.linalg.norm(w_pred - w_true) < 0.05 * np.linalg.norm(w_true), (w_pred, w_true)
    checked += 2
    assert checked == 6
    # the stator gauge adds its own sigma: a turn of the stator moves the pose by itself
    g = RigModel(dataclasses.replace(dual, uncertainty=UncertaintySpec(**ZERO, stator_rotation_deg=0.1)))
    assert g.term_rad(base, lines, inl, 5.0) == pytest.approx(math.radians(0.5), rel=1e-9)


# --------------------------------------------------------------------------- the case


def _run(rig_true, traj, frames, rig_file, th):
    from gridvision.motion.evaluate import rotation_errors_deg
    from gridvision.rig.window import Window

    tr = Tracker(rig_file, RecoverConfig(thresholds=th), init_R=traj.R_stator_from_rotor[0])
    out = []
    for i, fr in enumerate(frames):
        fs = {c.name: (fr[c.name], Window.full(c.width_px, c.height_px)) for c in rig_file.cameras}
        est = tr.step(fs, float(traj.t_s[i]))
        err = (
            float("nan")
            if est.R_stator_from_rotor is None
            else float(rotation_errors_deg(est.R_stator_from_rotor[None], traj.R_stator_from_rotor[i][None])[0, 0])
        )
        out.append((est.status, err, est.protection_deg, est.reason))
    return out


def _shifted(rig, du, dv, unc):
    ss = tuple(
        dataclasses.replace(s, principal_point_px=((s.width_px - 1) / 2 + du, (s.height_px - 1) / 2 + dv))
        for s in rig.sensors
    )
    return dataclasses.replace(rig, sensors=ss, uncertainty=unc)


@pytest.mark.slow
def test_principal_points_off_by_2_1_px_breach_only_an_exact_rig():
    """Issue 19's first reproduction: both principal points (2, 1) px off in the rig file.  With
    the residual test as loose as the issue's frames made it (its renderer's bias, here a 0.15 px
    floor), an exact rig gives ok frames 0.36 deg off with a 0.02 deg protection level; the same
    file stating its principal points to 2 px gives no ok frame beyond its protection level, and
    a frame it rejects says to calibrate."""
    dual, traj, frames = _frames(6)
    th = dataclasses.replace(judge.Thresholds(), residual_floor_px=0.15)
    exact = _run(dual, traj, frames, _shifted(dual, 2.0, 1.0, EXACT), th)
    breaches = [r for r in exact if r[0] == "ok" and not r[1] <= r[2]]
    assert len(breaches) >= 4 and all(0.3 < r[1] < 0.45 for r in breaches)
    pp2 = UncertaintySpec(**{**ZERO, "principal_point_px": 2.0})
    declared = _run(dual, traj, frames, _shifted(dual, 2.0, 1.0, pp2), th)
    assert not [r for r in declared if r[0] == "ok" and not r[1] <= r[2]]
    assert all(r[0] != "ok" for r in declared) and "calibrate" in declared[-1][3]
    # (1, 0.5) px off, stated to 0.5 px: the default thresholds keep the frames ok, within their bound
    half = _run(
        dual,
        traj,
        frames,
        _shifted(dual, 1.0, 0.5, UncertaintySpec(**{**ZERO, "principal_point_px": 0.5})),
        judge.Thresholds(),
    )
    oks = [r for r in half if r[0] == "ok"]
    assert len(oks) >= 4 and all(r[1] <= r[2] for r in oks) and all(r[1] > 0.15 for r in oks)


def test_verdict_names_calibration_when_the_rig_term_dominates():
    th = judge.Thresholds()
    kw = dict(
        residual_px=0.01,
        scatter_px=0.01,
        sensors=[],
        codes="n/a",
        motion_rad=float("nan"),
        motion_allowed_rad=float("nan"),
        identity_known=True,
        identity_why="",
        th=th,
    )
    s, why = judge.verdict(**kw, protection_rad_=math.radians(0.9), rig_rad_=math.radians(0.8))
    assert s == "lost" and "calibrate" in why and "0.800 deg" in why
    s, why = judge.verdict(**kw, protection_rad_=math.radians(0.9), rig_rad_=math.radians(0.1))
    assert s == "lost" and "calibrate" not in why
    assert judge.verdict(**kw, protection_rad_=math.radians(0.4), rig_rad_=math.radians(0.3))[0] == "ok"


def test_a_rig_lost_to_its_own_uncertainty_is_followed_not_reacquired(monkeypatch):
    """An uncalibrated rig (workshop tolerances) on a turning rotor: every frame lost for the
    rig's uncertainty, the reason saying to calibrate; the tracker follows the frames' poses (no
    acquisition after the start, each of which cost 50-100 ms) and its prediction keeps up with
    the rotor, as for an ok frame."""
    from scipy.spatial.transform import Rotation

    from gridvision.core.conventions import exp_so3
    from gridvision.motion.trajectory import constant_rate
    from gridvision.render import RigRenderer
    from gridvision.rig.readout import quarter_window

    base = preset("patent-dual")
    rig = dataclasses.replace(base, uncertainty=WORKSHOP)
    traj = constant_rate((1.0, 0.0, 0.0), 90.0, 0.1, 480.0, start=exp_so3(np.deg2rad(20.0) * np.array([0, 0, 1.0])))
    wins = {c.name: quarter_window(c.spec) for c in base.cameras}
    r = RigRenderer(base, windows=wins)
    trk = Tracker(rig, RecoverConfig(), init_R=traj.R_stator_from_rotor[0])
    calls = []
    real = trk._acquire
    monkeypatch.setattr(trk, "_acquire", lambda *a: calls.append(1) or real(*a))
    assert judge.rig_limited("... 4.2 deg " + judge.RIG_LIMITED + " ([uncertainty]) ...")
    for k in range(len(traj)):
        imgs = r.render(traj.R_stator_from_rotor[k], frame_index=k)
        est = trk.step({n: (im, wins[n]) for n, im in imgs.items()}, traj.t_s[k])
        assert est.status == "lost" and judge.rig_limited(est.reason) and "calibrate" in est.reason, est.reason
    r.close()
    assert calls == [] and len(traj) == 49
    # the prediction for the next frame is where the rotor is (0.19 deg a frame at 90 deg/s)
    t_next = traj.t_s[-1] + 1 / 480.0
    R_true = Rotation.from_rotvec([np.deg2rad(90.0) / 480.0, 0, 0]) * Rotation.from_matrix(traj.R_stator_from_rotor[-1])
    err = np.rad2deg((Rotation.from_matrix(trk.predict(t_next)) * R_true.inv()).magnitude())
    assert err < 0.05, err


def test_hand_written_readme_rig_stays_exact_in_the_corpus():
    assert hostile.readme_rig().uncertainty.exact
    assert rig_from_mapping({"sensor": [{"name": "Q1"}]}, "x").uncertainty == WORKSHOP


# --------------------------------------------------------------------------- calibrate's posterior


class _Points:
    """The fields of :class:`gridvision.encoder.extract.LinePoints` the rig term reads."""

    def __init__(self, uv, family, index, mm_per_px):
        self.uv_px, self.family, self.index, self.mm_per_px = uv, family, index, mm_per_px

    def __len__(self):
        return len(self.family)


@pytest.mark.slow
def test_calibrated_rig_carries_its_posterior_and_it_bounds_the_poses():
    """calibrate's posterior, written as the calibrated rig's [uncertainty], bounds the error of
    poses fitted through the calibrated rig (exact line points of the mis-built rig, so the
    noise term is nil and only the rig term can hold the error); without --home the gauge's
    sigma is what the nominal tolerances leave of the mean mounting."""
    import importlib.util
    from pathlib import Path

    # the calibration tests' synthetic rig and association (tests/calibrate/test_calibrate.py),
    # loaded by path: pytest puts that folder on sys.path only when it collects it first
    spec = importlib.util.spec_from_file_location(
        "_calibration_tests", Path(__file__).resolve().parents[1] / "calibrate" / "test_calibrate.py"
    )
    tc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tc)
    NOMINAL, TRUE, _poses, synthetic_association = tc.NOMINAL, tc.TRUE, tc._poses, tc.synthetic_association

    from gridvision.calibrate import PARAMETERS, adjust, calibrated_rig
    from gridvision.core.conventions import angle_between_rotations
    from gridvision.rig.uncertainty import posterior_uncertainty

    R = _poses(24)
    assoc = synthetic_association(TRUE, R)
    params, _, sigma, _, _, _, (labels, cov) = adjust(NOMINAL, assoc, home=R[0], with_covariance=True)
    assert "Q1.k3" not in labels and len(labels) == 2 * (len(PARAMETERS) - 1)
    i = labels.index("Q2.cx")
    assert math.sqrt(cov[i, i]) == pytest.approx(sigma["Q2"][PARAMETERS.index("cx")], rel=1e-9)
    unc, gauge = posterior_uncertainty(NOMINAL, labels, cov, home_known=True)
    assert gauge == 0.0 and unc.parameters == labels and not unc.exact
    cal = dataclasses.replace(calibrated_rig(NOMINAL, params), uncertainty=unc)
    model = RigModel(cal)
    errs, terms = [], []
    for f in range(len(R)):
        lines = {}
        for s, cam in enumerate(cal.cameras):
            sel = (assoc.frame == f) & (assoc.sensor == s)
            lp = _Points(assoc.uv_px[sel], assoc.family[sel], assoc.index[sel], assoc.mm_per_px[sel])
            lines[cam.spec.name] = (cam, lp)
        n = sum(len(lp) for _, lp in lines.values())
        d = np.concatenate([cam.intersect_sphere(lp.uv_px)[0] for cam, lp in lines.values()]) / cal.radius_mm
        obs = solvers.LineObservations(
            d,
            np.concatenate([lp.family for _, lp in lines.values()]),
            np.concatenate([lp.index for _, lp in lines.values()]),
            np.concatenate([lp.mm_per_px for _, lp in lines.values()]),
            np.concatenate([np.full(len(lp), s) for s, (_, lp) in enumerate(lines.values())]),
        )
        Rf = solvers.fit_rotation(R[f], obs, cal.grid, cal.radius_mm).R_stator_from_rotor
        errs.append(math.degrees(angle_between_rotations(Rf, R[f])))
        terms.append(math.degrees(model.term_rad(Rf, lines, np.ones(n, bool), 5.0)))
    errs, terms = np.array(errs), np.array(terms)
    assert np.all(errs <= terms) and terms.max() < 0.5, (errs.max(), terms.min(), terms.max())
    # the posterior replaces the workshop sigmas of what was adjusted: without it the same rig
    # states 5 px, 0.5 deg ... and the term is far above the alert limit
    bare = RigModel(dataclasses.replace(cal, uncertainty=dataclasses.replace(unc, parameters=(), covariance=())))
    assert math.degrees(bare.term_rad(Rf, lines, np.ones(n, bool), 5.0)) > 10 * terms[-1]
    # the nominal rig (exact, so workshop tolerances are taken): hypot(0.5 deg, 5 px / f) / sqrt(2)
    f_px = min(NOMINAL.cameras[0].fx_px, NOMINAL.cameras[0].fy_px)
    _, g = posterior_uncertainty(NOMINAL, labels, cov, home_known=False)
    assert g == pytest.approx(math.hypot(0.5, math.degrees(5.0 / f_px)) / math.sqrt(2), rel=1e-9)


def test_a_renders_rig_toml_from_before_the_table_is_exact(tmp_path):
    """Renders written before [uncertainty] existed (renders/sample) keep their results: their
    rig.toml beside a gridvision dataset.json is the frames' truth."""
    text = "[[sensor]]\nname = 'Q1'\n"
    (tmp_path / "rig.toml").write_text(text)
    assert load_rig(tmp_path / "rig.toml").uncertainty == WORKSHOP
    (tmp_path / "dataset.json").write_text('{"format": "gridvision-dataset/1"}')
    assert load_rig(tmp_path / "rig.toml").uncertainty == EXACT
    (tmp_path / "mine.toml").write_text(text)  # another name: hand-written
    assert load_rig(tmp_path / "mine.toml").uncertainty == WORKSHOP
    (tmp_path / "rig.toml").write_text(text + "\n[uncertainty]\nprincipal_point_px = 1.0\n")
    assert load_rig(tmp_path / "rig.toml").uncertainty.principal_point_px == 1.0
