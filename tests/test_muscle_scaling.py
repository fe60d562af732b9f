"""Paper eq. 1 (fitting/muscle_scaling.py) against a closed form derived here with scipy.

Closed form: with d = I - O, a point p = O + x d_hat + w (w normal to d) goes to
O_s + R (S_z x d_hat + cross_ratio S_z w), R the shortest rotation taking d to d_s = I_s - O_s
(scipy `Rotation.align_vectors`), S_z = |d_s| / |d|. Tolerance 1e-6 m everywhere (in practice
the error is ~1e-15 m).
"""

import mujoco
import musclemimic_models
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fitting.muscle_scaling import CROSS_RATIO, apply_eq1, eq1_matrices, eq1_matrix
from scenes.errors import InputError

TOL_M = 1e-6


@pytest.fixture(scope="module")
def action_lines():
    """Site positions (metres, qpos0) of every MyoFullBody tendon with >= 2 sites."""
    model, data = musclemimic_models.load("myofullbody")
    mujoco.mj_kinematics(model, data)
    lines = []
    for t in range(model.ntendon):
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        kinds = model.wrap_type[adr : adr + num]
        ids = model.wrap_objid[adr : adr + num][kinds == mujoco.mjtWrap.mjWRAP_SITE]
        if len(ids) >= 2:
            lines.append(data.site_xpos[ids].copy())
    assert len(lines) >= 416
    return lines


def closed_form(points, o, i, o_s, i_s, cross_ratio=CROSS_RATIO):
    d, d_s = i - o, i_s - o_s
    s_z = np.linalg.norm(d_s) / np.linalg.norm(d)
    d_hat = d / np.linalg.norm(d)
    rot, _ = Rotation.align_vectors(d_s[None], d_hat[None])
    rel = points - o
    along = np.outer(rel @ d_hat, d_hat)
    perp = rel - along
    return o_s + rot.apply(s_z * along + cross_ratio * s_z * perp)


def similarity(rng):
    rot = Rotation.random(random_state=rng)
    scale = rng.uniform(0.7, 1.4)
    shift = rng.uniform(-0.3, 0.3, 3)
    return lambda p: scale * rot.apply(p) + shift


def test_real_muscles_under_a_similarity_land_on_the_closed_form(action_lines):
    rng = np.random.default_rng(11)
    move = similarity(rng)
    o = np.array([line[0] for line in action_lines])
    i = np.array([line[-1] for line in action_lines])
    mats = eq1_matrices(o, i, move(o), move(i))
    assert mats.shape == (len(action_lines), 4, 4)
    worst = 0.0
    for k, line in enumerate(action_lines):
        # the via points plus random off-line points around the muscle (a few cm)
        pts = np.concatenate([line, line[0] + rng.normal(0.0, 0.03, (8, 3))])
        got = apply_eq1(pts, mats[k])
        want = closed_form(pts, o[k], i[k], move(o[k]), move(i[k]))
        worst = max(worst, float(np.abs(got - want).max()))
        np.testing.assert_allclose(got[0], move(o[k]), atol=TOL_M)
        np.testing.assert_allclose(got[len(line) - 1], move(i[k]), atol=TOL_M)
    print(f"eq. 1 worst error over {len(action_lines)} muscles: {worst:.2e} m")
    assert worst < TOL_M, worst


def test_line_points_scale_along_and_offsets_scale_by_cross_ratio():
    rng = np.random.default_rng(3)
    move = similarity(rng)
    o, i = np.array([0.02, -0.05, 1.1]), np.array([0.05, -0.03, 0.8])
    o_s, i_s = move(o), move(i)
    m = eq1_matrix(o, i, o_s, i_s)
    s_z = np.linalg.norm(i_s - o_s) / np.linalg.norm(i - o)
    x = np.linspace(-0.5, 1.5, 9)
    np.testing.assert_allclose(
        apply_eq1(o + np.outer(x, i - o), m), o_s + np.outer(x, i_s - o_s), atol=TOL_M
    )
    d_hat = (i - o) / np.linalg.norm(i - o)
    w = np.cross(d_hat, rng.normal(size=(6, 3)))  # offsets normal to the line
    moved = apply_eq1(o + 0.3 * (i - o) + w, m) - apply_eq1(o + 0.3 * (i - o), m)
    np.testing.assert_allclose(
        np.linalg.norm(moved, axis=1), CROSS_RATIO * s_z * np.linalg.norm(w, axis=1), atol=TOL_M
    )
    d_s_hat = (i_s - o_s) / np.linalg.norm(i_s - o_s)
    np.testing.assert_allclose(moved @ d_s_hat, 0.0, atol=TOL_M)


def test_when_the_rotation_is_minimal_it_is_the_applied_rotation():
    """A similarity whose rotation axis is normal to OI: R = Q, p' = O_s + s Q (x + 0.4 w)."""
    o, i = np.array([0.1, 0.0, 0.9]), np.array([0.1, 0.05, 0.6])
    d = i - o
    axis = np.cross(d, [1.0, 0.0, 0.0])
    q = Rotation.from_rotvec(0.8 * axis / np.linalg.norm(axis))
    s, shift = 1.25, np.array([0.0, 0.2, -0.1])
    o_s, i_s = s * q.apply(o) + shift, s * q.apply(i) + shift
    pts = np.random.default_rng(5).normal(o, 0.05, (20, 3))
    d_hat = d / np.linalg.norm(d)
    rel = pts - o
    along = np.outer(rel @ d_hat, d_hat)
    want = o_s + s * q.apply(along + 0.4 * (rel - along))
    np.testing.assert_allclose(apply_eq1(pts, eq1_matrix(o, i, o_s, i_s)), want, atol=TOL_M)


@pytest.mark.parametrize("ratio", [0.4, 1.0, 0.25])
def test_cross_ratio_is_configurable(ratio):
    o, i = np.zeros(3), np.array([0.0, 0.0, -0.3])
    o_s, i_s = np.array([0.1, 0.0, 0.0]), np.array([0.1, 0.0, -0.45])  # theta = 0, S_z = 1.5
    m = eq1_matrix(o, i, o_s, i_s, cross_ratio=ratio)
    np.testing.assert_allclose(m[:3, :3], np.diag([1.5 * ratio, 1.5 * ratio, 1.5]), atol=1e-12)
    pts = np.array([[0.02, -0.01, -0.1], [0.0, 0.03, -0.2]])
    np.testing.assert_allclose(
        apply_eq1(pts, m), closed_form(pts, o, i, o_s, i_s, ratio), atol=TOL_M
    )


@pytest.mark.parametrize("gap", [0.0, 1e-9, 1e-6])
def test_antiparallel_and_nearly_antiparallel_lines(gap):
    """theta ~ pi: OA vanishes; the result must still map O -> O_s, I -> I_s, be a proper
    rotation times the eq. 1 scaling, and keep offsets normal to the new line."""
    o, i = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.7])
    o_s = np.array([0.05, 0.1, 0.4])
    i_s = o_s + 0.36 * np.array([gap, 0.0, 1.0]) / np.linalg.norm([gap, 0.0, 1.0])
    m = eq1_matrix(o, i, o_s, i_s)
    np.testing.assert_allclose(apply_eq1(np.stack([o, i]), m), np.stack([o_s, i_s]), atol=1e-9)
    s_z = 1.2
    scale = np.diag([0.4 * s_z, 0.4 * s_z, s_z])  # d_hat = -Z, so the scaling is diagonal here
    rot = m[:3, :3] @ np.linalg.inv(scale)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    if gap:
        np.testing.assert_allclose(
            apply_eq1(o + np.array([0.01, 0.02, -0.1]), m),
            closed_form(o + np.array([[0.01, 0.02, -0.1]]), o, i, o_s, i_s)[0],
            atol=TOL_M,
        )


def test_batched_matrices_equal_single_ones_and_batched_apply():
    rng = np.random.default_rng(8)
    o, i = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    o_s, i_s = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    mats = eq1_matrices(o, i, o_s, i_s)
    for k in range(5):
        np.testing.assert_array_equal(mats[k], eq1_matrix(o[k], i[k], o_s[k], i_s[k]))
    pts = rng.normal(size=(5, 7, 3))
    batched = apply_eq1(pts, mats)
    for k in range(5):
        np.testing.assert_allclose(batched[k], apply_eq1(pts[k], mats[k]), atol=1e-14)
    np.testing.assert_allclose(mats[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)), atol=0)


def test_bad_input_is_reported():
    z = np.zeros(3)
    with pytest.raises(InputError, match="muscle 0 has zero length"):
        eq1_matrix(z, z, z, np.ones(3))
    with pytest.raises(InputError, match="same length"):
        eq1_matrices(np.zeros((2, 3)), np.ones((3, 3)), np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        eq1_matrix([np.nan, 0, 0], np.ones(3), z, np.ones(3))
    with pytest.raises(InputError, match="cross_ratio"):
        eq1_matrix(z, np.ones(3), z, np.ones(3), cross_ratio=-1.0)
