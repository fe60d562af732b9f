"""Range of motion: the pose library, and a run on john's fit against LBS."""

import numpy as np
import pytest

from scenes.errors import InputError
from sim.app.rom import ROM_POSES, pose_motion, run_rom, select_poses


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


def _bone(skeleton, name, rot):
    j = skeleton.index(name)
    return rot[j] @ (skeleton.tails[j] - skeleton.heads[j])


def test_poses_reach_their_angles(model):
    sk = model.skeleton
    rot, _ = pose_motion(sk, select_poses("knee_flexion_140")[0])
    thigh, shin = _bone(sk, "LeftUpLeg", rot), _bone(sk, "LeftLeg", rot)
    angle = np.degrees(np.arccos(thigh @ shin / np.linalg.norm(thigh) / np.linalg.norm(shin)))
    assert angle == pytest.approx(140.0, abs=1e-6)
    assert shin @ (0.0, 1.0, 0.0) > 0  # the shin swings back
    rot, _ = pose_motion(sk, select_poses("hip_flexion_110")[0])
    rest = sk.tails[sk.index("LeftUpLeg")] - sk.heads[sk.index("LeftUpLeg")]
    moved = _bone(sk, "LeftUpLeg", rot)
    turned = np.degrees(np.arccos(rest @ moved / np.linalg.norm(rest) ** 2))
    assert turned == pytest.approx(110.0, abs=1e-6) and moved[1] < 0  # forward (-Y)
    rest_rot, rest_trans = pose_motion(sk, ROM_POSES[0], share=0.0)
    assert np.allclose(rest_rot, np.eye(3)) and np.allclose(rest_trans, 0.0)


def test_both_sides_of_a_combination_mirror(model):
    sk = model.skeleton
    rot, _ = pose_motion(sk, select_poses("squat")[0])
    left, right = _bone(sk, "LeftLeg", rot), _bone(sk, "RightLeg", rot)
    assert np.allclose(left * (-1, 1, 1), right, atol=0.02)


def test_unknown_pose_is_one_clear_error():
    with pytest.raises(InputError, match="unknown pose 'splits'"):
        select_poses("knee_flexion_140,splits")


def test_rom_run_keeps_the_kneecap_in_and_writes_closeups(model, tmp_path):
    from pxr import Usd

    result = run_rom(
        model,
        tmp_path / "rom.usdc",
        poses=select_poses("knee_flexion_140"),
        pictures=tmp_path / "closeups",
        ramp=2,
    )
    stage = Usd.Stage.Open(str(tmp_path / "rom.usdc"))
    assert stage.GetEndTimeCode() - stage.GetStartTimeCode() == 4  # up 0..2, down 1, 0
    (row,) = result.rows
    assert row["pose"] == "knee_flexion_140" and row["frame"] == 2
    ours, lbs = row["anatomorph"], row["lbs"]
    assert lbs["bone_outside_excess_max"] > 0.02  # LBS: the kneecap comes through
    assert ours["bone_outside_excess_max"] < 0.005
    assert ours["muscle_outside_share"] < lbs["muscle_outside_share"]
    assert result.worst["lbs"]["bone_outside_worst"].endswith("patella")
    (picture,) = result.pictures
    from PIL import Image

    assert Image.open(picture).size[0] > 800  # ours beside LBS


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--poses", "splits"], "unknown pose 'splits'"), (["--ramp", "0"], "--ramp 0")],
)
def test_rom_command_bad_options_are_one_line(tmp_path, extra, message):
    import subprocess
    import sys

    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim.app.cli",
            "rom",
            "john",
            "-o",
            str(tmp_path / "r.usdc"),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.usdc").exists()
