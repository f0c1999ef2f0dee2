"""The one sequence driver: what it hands each tracker, and what it makes of unreadable frames."""

import numpy as np

from gridvision.encoder.sequence import drive
from gridvision.encoder.tracking import PoseEstimate, RecoverConfig
from gridvision.io.frames import Frame
from gridvision.motion.trajectory import table2, truth_velocity
from gridvision.render import RigRenderer
from gridvision.render.frames import rendered
from gridvision.rig.spec import Window, preset


class FakeTracker:
    """Records what it was given; answers ok with a reason naming the call."""

    made = 0

    def __init__(self):
        FakeTracker.made += 1
        self.config = RecoverConfig()
        self.calls = []

    def step(self, images, t_s):
        self.calls.append((sorted(images), t_s))
        return PoseEstimate("ok", f"call {len(self.calls)}", np.eye(3))


def test_every_tracker_gets_every_frame_and_unreadable_frames_are_bad_images():
    img = np.zeros((165, 192), np.uint8)
    w = Window.full(192, 165)
    frames = [
        Frame(0, 0.0, {"Q1": (img, w), "Q2": (img, w)}),
        Frame(1, 0.1, {}, ("Q1/000001.png: frame file missing", "Q2/000001.png: not a readable image")),
        Frame(2, 0.2, {"Q2": (img, w)}, ("Q1/000002.png: frame file missing",)),
    ]
    a, b = FakeTracker(), FakeTracker()
    steps = list(drive(frames, {"a": a, "b": b}))
    assert [s.frame.index for s in steps] == [0, 1, 2]
    assert a.calls == b.calls == [(["Q1", "Q2"], 0.0), (["Q2"], 0.2)]  # frame 1 never reaches them
    bad = steps[1].estimates["a"]
    assert bad.status == "bad-image" and "frame file missing" in bad.reason and "not a readable" in bad.reason
    assert steps[2].estimates["b"].reason == "Q1/000002.png: frame file missing; call 2"
    assert all(s.seconds["a"] >= 0 for s in steps)


def test_fresh_makes_a_new_tracker_for_every_frame():
    img = np.zeros((165, 192), np.uint8)
    frames = [Frame(i, i / 30, {"Q1": (img, Window.full(192, 165))}) for i in range(4)]
    FakeTracker.made = 0
    first = FakeTracker()
    steps = list(drive(frames, {"x": first}, fresh=lambda name: FakeTracker()))
    assert FakeTracker.made == 1 + 4 and first.calls == []
    assert all(s.estimates["x"].reason == "call 1" for s in steps)


def test_rendered_frames_are_the_renderers_images_at_the_trajectorys_times():
    rig = preset("patent-dual")
    traj = table2(("XY",), frame_rate_hz=30.0)
    r = RigRenderer(rig)
    got = list(rendered(rig, traj, frames=[0, 40]))
    assert [f.index for f in got] == [0, 40] and got[1].t_s == traj.t_s[40]
    for f in got:
        ref = r.render(traj.R_stator_from_rotor[f.index], frame_index=f.index)
        for name, (img, win) in f.images.items():
            assert np.array_equal(img, ref[name]) and win == Window.full(192, 165)


def test_truth_velocity_is_the_constant_rate_between_the_first_two_poses():
    from scipy.spatial.transform import Rotation

    w = np.array([0.3, -0.2, 0.5])
    R0 = Rotation.from_rotvec([0.1, 0.2, 0.3])
    R = np.stack([R0.as_matrix(), (Rotation.from_rotvec(w * 0.01) * R0).as_matrix()])
    assert np.allclose(truth_velocity(R, np.array([0.0, 0.01])), w, atol=1e-9)
    assert truth_velocity(R[:1], np.array([0.0])) is None
