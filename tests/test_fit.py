"""The whole fit (paper §4) on the real built-in bodies, and the FittedModel file format."""

import numpy as np
import pytest

from fitting.fit import FitParams, fit_body
from fitting.fitted_model import FORMAT_VERSION, load_fitted_model
from fitting.npz_io import ContainerError, save_container
from scenes.body import builtin_body
from scenes.generic_model import load_generic_model
from scenes.inside import points_inside
from scenes.muscle_mesh import slice_samples

PINNED = [
    ("LeftUpLeg", "LHipJoint"),
    ("LeftLeg", "LeftUpLeg"),
    ("LeftFoot", "LeftLeg"),
    ("LeftArm", "LeftShoulder"),
    ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"),
    ("RightUpLeg", "RHipJoint"),
    ("RightLeg", "RightUpLeg"),
    ("RightFoot", "RightLeg"),
    ("RightArm", "RightShoulder"),
    ("RightForeArm", "RightArm"),
    ("RightHand", "RightForeArm"),
]


@pytest.fixture(scope="module")
def fits():
    generic = load_generic_model()
    return {name: fit_body(builtin_body(name), generic=generic) for name in ("john", "mary")}


@pytest.mark.parametrize("name", ["john", "mary"])
def test_muscles_inside_skin_and_out_of_bones(fits, name):
    model = fits[name]
    samples = slice_samples(model.slice_centres, model.slice_axes, 20).reshape(-1, 3)
    inside = points_inside(model.skin_vertices, model.skin_faces, samples)
    assert inside.all(), f"{(~inside).sum()} muscle samples outside the skin"
    criteria = model.metadata["criteria"]
    assert criteria["muscle_samples_in_skin"]["fraction"] == 1.0
    assert criteria["muscle_bone_penetration"]["max_m"] <= 0.002


@pytest.mark.parametrize("name", ["john", "mary"])
def test_bones_inside_skin(fits, name):
    model = fits[name]
    inside = points_inside(model.skin_vertices, model.skin_faces, model.bone_vertices)
    assert inside.mean() >= 0.98, inside.mean()


@pytest.mark.parametrize("name", ["john", "mary"])
def test_scaled_joints_equal_the_skin_skeleton(fits, name):
    """Generic hip/knee/ankle/shoulder/elbow/wrist centres carried by the fitted maps land on
    the skin skeleton's joints."""
    model = fits[name]
    generic = load_generic_model()
    names = list(model.map_names)
    for joint, parent in PINNED:
        q = names.index(parent)
        g = generic.skeleton.heads[generic.skeleton.index(joint)]
        frame_g, frame_s = model.map_generic_frames[q], model.map_skin_frames[q]
        local = frame_g.T @ (g - model.map_generic_origins[q])
        local = local * [
            model.map_axial_scale[q],
            model.map_cross_scale[q],
            model.map_cross_scale[q],
        ]
        mapped = model.map_skin_origins[q] + frame_s @ local
        expected = model.joint_heads[list(model.joint_names).index(joint)]
        np.testing.assert_allclose(mapped, expected, atol=1e-6, err_msg=joint)


def test_every_slice_records_its_limit(fits):
    model = fits["john"]
    names = model.metadata["limit_names"]
    assert model.slice_limits.shape == model.slice_centres.shape[:2]
    assert set(np.unique(model.slice_limits)) <= set(range(len(names)))
    assert sum(model.metadata["limit_counts"].values()) == model.slice_limits.size


def test_round_trip_is_bit_identical(fits, tmp_path):
    model = fits["john"]
    path = model.save(tmp_path / "john.fit.npz")
    loaded = load_fitted_model(path)
    for field in ("skin_vertices", "bone_vertices", "slice_axes", "slice_limits", "lbs_weights"):
        a, b = getattr(model, field), getattr(loaded, field)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
    for key, array in model.anchors.to_arrays().items():
        assert loaded.anchors.to_arrays()[key].tobytes() == array.tobytes(), key
    assert loaded.muscle_names == model.muscle_names
    assert loaded.metadata["criteria"] == model.metadata["criteria"]
    assert load_fitted_model(path).skin_faces.tobytes() == loaded.skin_faces.tobytes()


def test_other_version_and_corruption_are_refused(fits, tmp_path):
    old = save_container(
        tmp_path / "old.fit.npz",
        format_name="anatomorph-fitted-model",
        version=FORMAT_VERSION + 1,
        metadata={},
        arrays={},
    )
    with pytest.raises(ContainerError, match="version"):
        load_fitted_model(old)
    good = fits["john"].save(tmp_path / "good.fit.npz")
    data = good.read_bytes()
    (tmp_path / "cut.fit.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ContainerError, match="cut.fit.npz"):
        load_fitted_model(tmp_path / "cut.fit.npz")


def test_fit_is_deterministic(fits):
    again = fit_body(builtin_body("john"), FitParams())
    assert again.slice_axes.tobytes() == fits["john"].slice_axes.tobytes()
    assert again.bone_vertices.tobytes() == fits["john"].bone_vertices.tobytes()
