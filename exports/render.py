"""CPU preview renderer: Warp ray casting (`wp.Mesh` + `wp.mesh_query_ray`), no OpenGL, no display.

A scene is a list of `SceneMesh` (points, triangles, colour, opacity). Opaque meshes (muscles,
bones) are merged into one `wp.Mesh`, translucent ones (the skin) into another; the kernel
(`exports.render_kernels.render_samples`) casts one ray per pixel sample: nearest opaque hit, the
floor z = `floor_z` with the body's shadow toward the key light, then up to `max_layers`
translucent layers in front, composited front to back with a Fresnel-like rim. Shading is smooth
(area-weighted vertex normals) and two-sided.

Anti-aliasing is adaptive and deterministic: pass 1 casts one ray through every pixel centre;
pixels whose colour or coverage differs from a neighbour's get 4 more samples on a rotated grid
(pass 2) and average all 5. Each pass is one kernel launch, one thread per sample. Colours are
linear RGB inside (the palette of `exports.usd_static`); images are sRGB uint8 (H, W, 3).

Cameras (`Camera`) are pinholes; `frame_camera` places one so the body fills the picture, for a
named view: "front" looks along +Y at the subject (who faces -Y), "back" along -Y, "left" from
the subject's left (+X) along -X, "right" from the right along +X, "side" = "right" (the subject
faces the picture's right, so a walk goes left to right).

Inputs: a `fitting.fitted_model.FittedModel` (`fitted_scene`, `render_fitted`, `fit_picture`)
or a USD stage written by `exports.usd_writer.UsdAnimationWriter`, read by
`exports.stage_reader.StageReader` (`render_stage_frames`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from exports.scene_mesh import SceneMesh
from exports.stage_reader import StageReader
from scenes.errors import InputError

#: view name -> horizontal viewing direction (camera forward, canonical frame).
VIEWS: dict[str, tuple[float, float, float]] = {
    "front": (0.0, 1.0, 0.0),
    "back": (0.0, -1.0, 0.0),
    "left": (-1.0, 0.0, 0.0),
    "right": (1.0, 0.0, 0.0),
    "side": (1.0, 0.0, 0.0),
}
#: Rotated-grid offsets of the 4 extra samples of an edge pixel (from its top-left corner).
RGSS_OFFSETS = np.array(
    [[0.375, 0.125], [0.875, 0.375], [0.625, 0.875], [0.125, 0.625]], dtype=np.float32
)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: at `eye`, looking at `target`, `up` roughly up, vertical field of view
    `fov_y_deg`, image `width` x `height` pixels."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    width: int = 640
    height: int = 480
    fov_y_deg: float = 30.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit forward, and right / up scaled to the image plane's half-extents at distance 1
        (the kernel's ray through image point (x, y) in [-1, 1]^2 is forward + x right + y up)."""
        f = np.asarray(self.target, float) - np.asarray(self.eye, float)
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, float))
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        half_h = np.tan(np.radians(self.fov_y_deg) / 2.0)
        return f, r * half_h * self.width / self.height, u * half_h

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (image plane distance for a 1-pixel grid)."""
        return 0.5 * self.height / np.tan(np.radians(self.fov_y_deg) / 2.0)


@dataclass(frozen=True)
class RenderSettings:
    """Look and quality of a render (defaults: the project's preview look).

    Attributes:
        antialias: "adaptive" (4 extra samples where a pixel differs from a neighbour),
            "full" (every pixel 1 + 4 samples) or "none".
        edge_threshold: colour difference (linear RGB, any channel) that marks an edge pixel.
        max_layers: translucent surfaces composited along a ray (2 per limb crossed).
        rim: how much more opaque translucent surfaces get where they turn away (0 = none).
        clip_plane: (nx, ny, nz, w): translucent hits with n . p > w are cut away; None: none.
        floor: draw the floor z = floor_z (with shadow) or not.
        floor_radius: metres from the body's centre where the floor starts to fade (it is gone
            at twice that); None: 1.5 x the scene's largest extent, at least 1.5 m.
        grid_spacing: floor grid, metres.
        light_azimuth_deg / light_elevation_deg: key light direction, relative to the camera
            (azimuth from the camera toward its left, elevation above the floor).
        key / fill / ambient: light intensities; shadow_strength: light the floor's shadow takes.
    """

    antialias: str = "adaptive"
    edge_threshold: float = 0.02
    max_layers: int = 6
    rim: float = 0.6
    clip_plane: tuple[float, float, float, float] | None = None
    floor: bool = True
    floor_z: float = 0.0
    floor_radius: float | None = None
    floor_color: tuple[float, float, float] = (0.80, 0.79, 0.76)
    grid_spacing: float = 0.5
    light_azimuth_deg: float = 40.0
    light_elevation_deg: float = 55.0
    key: float = 0.75
    fill: float = 0.25
    ambient: float = 0.30
    shadow_strength: float = 0.55
    sky_top: tuple[float, float, float] = (0.62, 0.68, 0.76)
    sky_horizon: tuple[float, float, float] = (0.88, 0.89, 0.90)

    def __post_init__(self) -> None:
        if self.antialias not in ("adaptive", "full", "none"):
            raise ValueError(f"antialias: expected adaptive, full or none, got {self.antialias!r}")
        if not (isinstance(self.max_layers, int) and self.max_layers >= 0):
            raise ValueError(f"max_layers: expected an integer >= 0, got {self.max_layers!r}")


@dataclass
class _Merged:
    """Several meshes merged into one wp.Mesh with per-face colour / opacity and smooth
    normals (the arrays the kernel reads)."""

    mesh: object
    indices: object
    normals: object
    face_color: object
    face_alpha: object
    bounds: np.ndarray


def _merge(meshes: Sequence[SceneMesh], device: str) -> _Merged | None:
    import warp as wp

    from exports.usd_static import vertex_normals

    if not meshes:
        return None
    pts, faces, colors, alphas, start = [], [], [], [], 0
    for m in meshes:
        p = np.asarray(m.points, dtype=np.float64)
        f = np.asarray(m.faces, dtype=np.int64)
        if p.ndim != 2 or p.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"{m.name}: expected points (N, 3) and faces (F, 3)")
        if len(f) and (f.min() < 0 or f.max() >= len(p)):
            raise ValueError(f"{m.name}: face indices outside 0..{len(p) - 1}")
        c = np.asarray(m.color, dtype=np.float32)
        c = np.broadcast_to(c, (len(f), 3)) if c.shape == (3,) else c
        if c.shape != (len(f), 3):
            raise ValueError(f"{m.name}: color: expected (3,) or ({len(f)}, 3), got {c.shape}")
        pts.append(p)
        faces.append(f + start)
        colors.append(c)
        alphas.append(np.full(len(f), m.opacity, dtype=np.float32))
        start += len(p)
    p = np.concatenate(pts)
    f = np.concatenate(faces)
    if len(f) == 0:
        return None
    if not np.isfinite(p).all():
        raise ValueError("scene points: non-finite values")
    normals = vertex_normals(p, f)
    flat = wp.array(f.astype(np.int32).ravel(), dtype=wp.int32, device=device)
    mesh = wp.Mesh(
        points=wp.array(p.astype(np.float32), dtype=wp.vec3, device=device), indices=flat
    )
    return _Merged(
        mesh=mesh,
        indices=flat,
        normals=wp.array(normals, dtype=wp.vec3, device=device),
        face_color=wp.array(np.concatenate(colors), dtype=wp.vec3, device=device),
        face_alpha=wp.array(np.concatenate(alphas), dtype=float, device=device),
        bounds=np.stack([p.min(axis=0), p.max(axis=0)]),
    )


@dataclass
class Scene:
    """Meshes prepared for rendering (BVHs built once; render many cameras with `render`)."""

    opaque: _Merged | None
    translucent: _Merged | None
    device: str = "cpu"
    _dummy: dict = field(default_factory=dict)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min / max corner of all meshes, metres."""
        b = [m.bounds for m in (self.opaque, self.translucent) if m is not None]
        if not b:
            return np.zeros((2, 3))
        b = np.stack(b)
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    def _empty(self):
        """Placeholder arrays for an absent part (the kernel does not read them)."""
        import warp as wp

        if not self._dummy:
            d = self.device
            self._dummy.update(
                indices=wp.zeros(3, dtype=wp.int32, device=d),
                normals=wp.zeros(1, dtype=wp.vec3, device=d),
                face_color=wp.zeros(1, dtype=wp.vec3, device=d),
                face_alpha=wp.zeros(1, dtype=float, device=d),
            )
        return self._dummy


def prepare_scene(meshes: Sequence[SceneMesh], device: str = "cpu") -> Scene:
    """Merge `meshes` into an opaque and a translucent `wp.Mesh` (module docstring)."""
    opaque = [m for m in meshes if m.opacity >= 1.0]
    translucent = [m for m in meshes if 0.0 < m.opacity < 1.0]
    return Scene(_merge(opaque, device), _merge(translucent, device), device)


def frame_camera(
    bounds: np.ndarray,
    view: str | Sequence[float] = "front",
    width: int = 640,
    height: int = 480,
    *,
    fov_y_deg: float = 30.0,
    elevation_deg: float = 8.0,
    margin: float = 0.06,
    distance: float | None = None,
    target: Sequence[float] | None = None,
) -> Camera:
    """A camera that frames the box `bounds` (2, 3) from `view` (a name in `VIEWS` or a
    horizontal viewing direction), looking `elevation_deg` down at the box centre (or `target`),
    with `margin` (fraction of the half-image) free on the tighter side. `distance`: use this
    camera distance instead (metres; `framing_distance` gives the one that fits)."""
    d = distance
    if d is None:
        d = framing_distance(
            bounds,
            view,
            width,
            height,
            fov_y_deg=fov_y_deg,
            elevation_deg=elevation_deg,
            margin=margin,
        )
    b = np.asarray(bounds, dtype=float)
    centre = b.mean(axis=0) if target is None else np.asarray(target, dtype=float)
    f = _forward(view, elevation_deg)
    return Camera(tuple(centre - d * f), tuple(centre), width, height, fov_y_deg)


def _forward(view: str | Sequence[float], elevation_deg: float) -> np.ndarray:
    if isinstance(view, str):
        if view not in VIEWS:
            raise InputError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
        h = np.asarray(VIEWS[view], dtype=float)
    else:
        h = np.array(view, dtype=float)
        if h.shape != (3,) or np.linalg.norm(h[:2]) < 1e-9:
            raise ValueError(f"view: expected a horizontal direction (3,), got {view!r}")
        h[2] = 0.0
        h /= np.linalg.norm(h)
    e = np.radians(elevation_deg)
    return np.cos(e) * h - np.sin(e) * np.array([0.0, 0.0, 1.0])


def framing_distance(
    bounds: np.ndarray,
    view: str | Sequence[float] = "front",
    width: int = 640,
    height: int = 480,
    *,
    fov_y_deg: float = 30.0,
    elevation_deg: float = 8.0,
    margin: float = 0.06,
) -> float:
    """Camera distance (metres) from the box centre at which all 8 corners of `bounds` project
    inside the image with `margin` to spare (see `frame_camera`)."""
    b = np.asarray(bounds, dtype=float)
    centre = b.mean(axis=0)
    f = _forward(view, elevation_deg)
    cam = Camera(tuple(centre - f), tuple(centre), width, height, fov_y_deg)
    fw, r, u = cam.basis()
    tx, ty = np.linalg.norm(r) * (1 - margin), np.linalg.norm(u) * (1 - margin)
    corners = np.array(
        [[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    rel = corners - centre
    x = np.abs(rel @ (r / np.linalg.norm(r)))
    y = np.abs(rel @ (u / np.linalg.norm(u)))
    z = rel @ fw
    return float(max(np.max(x / tx - z), np.max(y / ty - z), 1e-3))


def light_direction(camera: Camera, settings: RenderSettings) -> np.ndarray:
    """Unit vector toward the key light: `light_azimuth_deg` from the camera's direction toward
    its left, `light_elevation_deg` above the floor."""
    f = camera.basis()[0]
    fh = np.array([f[0], f[1], 0.0])
    fh = fh / np.linalg.norm(fh) if np.linalg.norm(fh) > 1e-9 else np.array([0.0, 1.0, 0.0])
    rh = np.cross(fh, [0.0, 0.0, 1.0])
    az, el = np.radians(settings.light_azimuth_deg), np.radians(settings.light_elevation_deg)
    h = -np.cos(az) * fh - np.sin(az) * rh
    out = np.cos(el) * h + np.sin(el) * np.array([0.0, 0.0, 1.0])
    return out / np.linalg.norm(out)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] (clipped) -> sRGB uint8."""
    c = np.clip(linear, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


@dataclass
class RenderResult:
    """image (H, W, 3) sRGB uint8; linear (H, W, 3) float32; coverage (H, W) float32: the
    fraction of a pixel's samples that met a mesh; samples: rays cast in each pass."""

    image: np.ndarray
    linear: np.ndarray
    coverage: np.ndarray
    samples: tuple[int, ...]


def _edges(color: np.ndarray, coverage: np.ndarray, threshold: float) -> np.ndarray:
    """(H, W) bool: pixels whose colour (any channel) differs from a 4- or diagonal neighbour's
    by more than `threshold`, or whose coverage differs."""
    h, w = coverage.shape
    key = np.concatenate([color, coverage[..., None] * (2.0 * threshold + 1.0)], axis=-1)
    out = np.zeros((h, w), dtype=bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = key[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
        b = key[max(0, dy) : h + min(0, dy), max(0, dx) : w + min(0, dx)]
        diff = np.abs(a - b).max(axis=-1) > threshold
        out[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)] |= diff
        out[max(0, dy) : h + min(0, dy), max(0, dx) : w + min(0, dx)] |= diff
    return out


def render(scene: Scene, camera: Camera, settings: RenderSettings | None = None) -> RenderResult:
    """Render `scene` through `camera` (module docstring); deterministic (same bits twice)."""
    import warp as wp

    from exports import render_kernels as rk

    s = settings or RenderSettings()
    w, h = int(camera.width), int(camera.height)
    if w < 1 or h < 1:
        raise ValueError(f"image size: expected positive width and height, got {w} x {h}")
    dev = scene.device
    f, r, u = camera.basis()
    light = light_direction(camera, s)
    bounds = scene.bounds
    centre = bounds.mean(axis=0)
    radius = s.floor_radius
    if radius is None:
        # From the largest extent (a standing body's height), so it stays put while limbs move.
        radius = max(1.5, 1.5 * float((bounds[1] - bounds[0]).max()))
    clip = (0.0, 0.0, 0.0, 1.0) if s.clip_plane is None else tuple(float(c) for c in s.clip_plane)
    empty = scene._empty()

    def part(m: _Merged | None, with_alpha: bool):
        if m is None:
            out = [0, wp.uint64(0), empty["indices"], empty["normals"], empty["face_color"]]
        else:
            out = [1, m.mesh.id, m.indices, m.normals, m.face_color]
        if with_alpha:
            out.append(empty["face_alpha"] if m is None else m.face_alpha)
        return out

    def cast(pixels: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(pixels)
        color = wp.empty(n, dtype=wp.vec3, device=dev)
        cover = wp.empty(n, dtype=float, device=dev)
        if n == 0:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
        wp.launch(
            rk.render_samples,
            dim=n,
            inputs=[
                wp.array(pixels.astype(np.int32), dtype=wp.int32, device=dev),
                wp.array(offsets.astype(np.float32), dtype=wp.vec2, device=dev),
                w,
                h,
                wp.vec3(*camera.eye),
                wp.vec3(*f),
                wp.vec3(*r),
                wp.vec3(*u),
                *part(scene.opaque, False),
                *part(scene.translucent, True),
                int(s.max_layers),
                float(s.rim),
                wp.vec4(*clip),
                int(bool(s.floor)),
                float(s.floor_z),
                wp.vec3(*centre),
                float(radius),
                wp.vec3(*s.floor_color),
                float(s.grid_spacing),
                wp.vec3(*light),
                float(s.key),
                float(s.fill),
                float(s.ambient),
                float(s.shadow_strength),
                wp.vec3(*s.sky_top),
                wp.vec3(*s.sky_horizon),
            ],
            outputs=[color, cover],
            device=dev,
        )
        return color.numpy(), cover.numpy()

    all_px = np.arange(w * h, dtype=np.int32)
    c0, v0 = cast(all_px, np.full((w * h, 2), 0.5, np.float32))
    color = c0.reshape(h, w, 3)
    coverage = v0.reshape(h, w)
    passes = (w * h,)
    if s.antialias != "none":
        if s.antialias == "full":
            edge_px = all_px
        else:
            edge_px = np.flatnonzero(_edges(color, coverage, s.edge_threshold).ravel())
        k = len(RGSS_OFFSETS)
        c1, v1 = cast(np.repeat(edge_px, k), np.tile(RGSS_OFFSETS, (len(edge_px), 1)))
        flat_c = color.reshape(-1, 3).copy()
        flat_v = coverage.reshape(-1).copy()
        flat_c[edge_px] = (flat_c[edge_px] + c1.reshape(-1, k, 3).sum(axis=1)) / (k + 1)
        flat_v[edge_px] = (flat_v[edge_px] + v1.reshape(-1, k).sum(axis=1)) / (k + 1)
        color, coverage = flat_c.reshape(h, w, 3), flat_v.reshape(h, w)
        passes = (w * h, len(edge_px) * k)
    return RenderResult(srgb_encode(color), color.astype(np.float32), coverage, passes)


# -- the fitted model --------------------------------------------------------------------------


def fitted_scene(
    model,
    skin_opacity: float = 0.35,
    *,
    n_around: int = 16,
    skin_points: np.ndarray | None = None,
) -> list[SceneMesh]:
    """Skin (translucent at `skin_opacity`; 0 leaves it out, 1 makes it opaque), muscles
    coloured by group and bones of a `FittedModel`. Muscle meshes: `scenes.muscle_mesh.
    muscle_meshes` with the first / last site of each muscle as origin / insertion.
    `skin_points` (V, 3): draw the skin there instead of at rest."""
    from exports.usd_static import BONE_COLOR, SKIN_COLOR, muscle_group_color
    from scenes.muscle_mesh import muscle_meshes

    if not 0.0 <= skin_opacity <= 1.0:
        raise InputError(f"skin_opacity: expected a number in [0, 1], got {skin_opacity!r}")
    ends = np.asarray(model.site_offsets, dtype=np.int64)
    sites = np.asarray(model.sites)
    verts, faces, _ = muscle_meshes(
        model.slice_centres,
        model.slice_axes,
        n_around,
        origins=sites[ends[:-1]],
        insertions=sites[ends[1:] - 1],
    )
    groups = sorted(set(model.muscle_groups))
    palette = np.array([muscle_group_color(g) for g in groups], dtype=np.float32)
    group_of = np.array([groups.index(g) for g in model.muscle_groups], dtype=np.intp)
    faces_per = len(faces) // max(len(model.muscle_names), 1)
    out = [
        SceneMesh(verts, faces, palette[np.repeat(group_of, faces_per)], 1.0, "muscles"),
        SceneMesh(model.bone_vertices, model.bone_faces, BONE_COLOR, 1.0, "bones"),
    ]
    if skin_opacity > 0.0:
        skin = model.skin_vertices if skin_points is None else skin_points
        out.append(SceneMesh(skin, model.skin_faces, SKIN_COLOR, float(skin_opacity), "skin"))
    return out


def cutaway_plane(bounds: np.ndarray, view: str = "front") -> tuple[float, float, float, float]:
    """A clip plane that removes the skin on the subject's left half (x above the centre) in
    a front or back view, and its front half (y below the centre) in a side view."""
    c = np.asarray(bounds, dtype=float).mean(axis=0)
    if view in ("left", "right", "side"):
        return (0.0, -1.0, 0.0, float(-c[1]))
    return (1.0, 0.0, 0.0, float(c[0]))


def render_fitted(
    model,
    view: str = "front",
    width: int = 640,
    height: int = 480,
    skin_opacity: float = 0.35,
    *,
    cutaway: bool = False,
    settings: RenderSettings | None = None,
    camera: Camera | None = None,
    device: str = "cpu",
) -> np.ndarray:
    """(H, W, 3) uint8 picture of a fitted model: translucent skin, muscles, bones, floor
    and shadow, framed from `view` (or through `camera`). `cutaway`: cut the skin away on one
    half (`cutaway_plane`)."""
    scene = prepare_scene(fitted_scene(model, skin_opacity), device)
    s = settings or RenderSettings()
    if cutaway:
        s = replace(s, clip_plane=cutaway_plane(scene.bounds, view))
    cam = camera or frame_camera(scene.bounds, view, width, height)
    return render(scene, cam, s).image


def fit_picture(
    model,
    path: str | os.PathLike,
    *,
    views: Sequence[str] = ("front", "side", "back"),
    width: int = 420,
    height: int = 640,
    skin_opacity: float = 0.35,
    device: str = "cpu",
) -> Path:
    """Write a PNG of the fitted model seen from `views` side by side (each `width` x `height`,
    the same camera distance so the sizes compare), labelled; returns the path."""
    from exports.contact_sheet import contact_sheet, write_png

    scene = prepare_scene(fitted_scene(model, skin_opacity), device)
    dist = max(framing_distance(scene.bounds, v, width, height) for v in views)
    images = [
        render(scene, frame_camera(scene.bounds, v, width, height, distance=dist)).image
        for v in views
    ]
    title = f"{model.name}: {len(model.muscle_names)} muscles, {len(model.bone_names)} bones"
    sheet = contact_sheet(images, list(views), columns=len(images), title=title)
    return write_png(path, sheet)


# -- USD stages --------------------------------------------------------------------------------


def render_stage_frames(
    path: str | os.PathLike | StageReader,
    frames: Sequence[float],
    view: str = "side",
    width: int = 640,
    height: int = 480,
    skin_opacity: float = 0.35,
    *,
    follow: bool = True,
    settings: RenderSettings | None = None,
    progress: Callable[[int], None] | None = None,
    device: str = "cpu",
) -> list[np.ndarray]:
    """Pictures (H, W, 3) uint8 of the stage (a path or a `StageReader`) at `frames`. One
    camera distance for all frames (the one that fits the largest body box); `follow`: the
    camera moves with the body's centre in the floor plane, else it frames all frames' bodies at
    once. `progress(i)` is called after frame i."""
    if not 0.0 <= skin_opacity <= 1.0:
        raise InputError(f"skin_opacity: expected a number in [0, 1], got {skin_opacity!r}")
    reader = path if isinstance(path, StageReader) else StageReader(path)
    frames = [reader.check_frame(float(f)) for f in frames]
    if not frames:
        raise InputError("frames: expected at least one frame")
    skins = [reader.skin_points(f) for f in frames]
    boxes = np.array([[p.min(axis=0), p.max(axis=0)] for p in skins])
    union = np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])
    if follow:
        size = (boxes[:, 1] - boxes[:, 0]).max(axis=0)
        local = np.stack([-size / 2, size / 2])
        dist = framing_distance(local, view, width, height)
    else:
        dist = framing_distance(union, view, width, height)
    images = []
    for i, (f, box) in enumerate(zip(frames, boxes, strict=True)):
        scene = prepare_scene(reader.meshes(f, skin_opacity), device)
        centre = box.mean(axis=0) if follow else union.mean(axis=0)
        centre[2] = union.mean(axis=0)[2]
        cam = frame_camera(box, view, width, height, distance=dist, target=centre)
        images.append(render(scene, cam, settings).image)
        if progress is not None:
            progress(i)
    return images
