"""A picture of a skin's skeleton: joints, bones and digit landmarks inside the translucent
skin, front and side, so a user can check a found skeleton before editing its JSON."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: Linear RGB of the joints, the bones between them and the landmarks.
JOINT_COLOR = (0.85, 0.12, 0.08)
BONE_COLOR = (0.95, 0.85, 0.55)
LANDMARK_COLOR = (0.1, 0.35, 0.9)
SKIN_COLOR = (0.9, 0.72, 0.6)
#: Sphere radii (metres) of joints and landmarks, bone stick radius.
JOINT_RADIUS = 0.012
LANDMARK_RADIUS = 0.005
BONE_RADIUS = 0.004


def _spheres(centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=1, radius=radius)
    v, f = np.asarray(ball.vertices), np.asarray(ball.faces)
    points = (centres[:, None, :] + v[None]).reshape(-1, 3)
    faces = (f[None] + len(v) * np.arange(len(centres))[:, None, None]).reshape(-1, 3)
    return points, faces


def _sticks(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    pts, fcs, base = [], [], 0
    for p, q in zip(a, b, strict=True):
        if np.linalg.norm(q - p) < 1e-6:
            continue
        stick = trimesh.creation.cylinder(radius=radius, segment=np.stack([p, q]), sections=8)
        pts.append(np.asarray(stick.vertices))
        fcs.append(np.asarray(stick.faces) + base)
        base += len(stick.vertices)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(pts), np.concatenate(fcs)


def skeleton_picture(
    body,
    path: str | os.PathLike,
    *,
    views: tuple[str, ...] = ("front", "side"),
    width: int = 480,
    height: int = 720,
    device: str = "cpu",
) -> Path:
    """Write a PNG of `body` (a `scenes.body.Body`): skin at 0.3 opacity, joints as red
    balls joined by bone sticks, digit landmarks (finger, toe and hand cubes) as small blue
    balls, each of `views` side by side with the same camera distance; returns the path."""
    from dataclasses import replace

    from exports.contact_sheet import contact_sheet, write_png
    from exports.render import (
        RenderSettings,
        SceneMesh,
        frame_camera,
        framing_distance,
        prepare_scene,
        render,
    )

    sk = body.skeleton
    has_parent = sk.parents >= 0
    jp, jf = _spheres(sk.heads, JOINT_RADIUS)
    bp, bf = _sticks(sk.heads[sk.parents[has_parent]], sk.heads[has_parent], BONE_RADIUS)
    digits = [k for k in sorted(body.landmarks) if any(t in k for t in ("finger", "toe", "hand"))]
    meshes = [
        SceneMesh(jp, jf, JOINT_COLOR, 1.0, "joints"),
        SceneMesh(body.vertices, body.faces, SKIN_COLOR, 0.3, "skin"),
    ]
    if len(bp):
        meshes.append(SceneMesh(bp, bf, BONE_COLOR, 1.0, "bones"))
    if digits:
        lp, lf = _spheres(np.array([body.landmarks[k] for k in digits]), LANDMARK_RADIUS)
        meshes.append(SceneMesh(lp, lf, LANDMARK_COLOR, 1.0, "landmarks"))
    scene = prepare_scene(meshes, device)
    settings = replace(RenderSettings(), floor_z=float(body.vertices[:, 2].min()))
    dist = max(framing_distance(scene.bounds, v, width, height) for v in views)
    images = [
        render(scene, frame_camera(scene.bounds, v, width, height, distance=dist), settings).image
        for v in views
    ]
    title = f"{body.name}: {len(sk.names)} joints, {len(digits)} digit landmarks"
    sheet = contact_sheet(images, list(views), columns=len(images), title=title)
    return write_png(path, sheet)
