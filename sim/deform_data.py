"""Per-frame data of the deformation: `DeformData`, the buffers one frame writes and the history
that carries from frame to frame, for one `sim.deform_model.DeformModel`.

The model holds what is fixed once built; this holds what changes. Several `DeformData` may
share one model (as mujoco_warp's Data share a Model).
"""

from __future__ import annotations

import numpy as np


class DeformData:
    """The per-frame device buffers and history of one deformation model (float32, metres).

    Args:
        model: the `sim.deform_model.DeformModel` whose sizes and rest state it takes.

    Attributes (M muscles, S slices, J segments, V skin vertices, F skin faces, P' sites with
    the wrap sites, N muscle surface points):
        rot (J,) mat33, trans (J,) vec3, twist (J,) float: this frame's segment motion and the
            twist each segment spreads along its length (`upload_motion`).
        sites (P',), curve_points (M S,), curve_frames (M S,) mat33, lengths (M,),
            end_t / end_u (M,) the transported frame at each insertion, curve_samples three
            scratch arrays of the spline samples: the action lines.
        scratch_c, scratch_a0, scratch_a1 (M S,) the unbulged slices, beta (M,) the bulge
            factors, volumes (M,) the unbulged lofted volumes.
        slice_c, slice_a0, slice_a1, area (M S,) the bulged slices and their area scales;
            rect_c, rect_a, rect_b (M (S + 2),) the anchoring rectangles.
        anchored (V,) the anchored skin; skinned, offsets (two), target (V,) the offset
            smoothing and the relaxation's targets; relax_buffers (two, V) the Jacobi iterates.
        centroids, area_vectors (F,), region_volumes (J,), region_inv_denominators (J,),
            crease_weights (V,), volume_directions (two, V): the volume restoration.
        skin_normals (V,), face_crosses (F,) their triangles' cross products,
            muscle_points (N,) the pressed muscle surface, muscle_points_tracked (N,) the
            points between the two passes of the long edges' press, edge_pushes (2 E,) and
            edge_directions (E,) that press's pushes: the muscle press;
            bone_push (V,) the bone press's pushes (m, zero between frames).
        skin_mesh: the `wp.Mesh` over the final skin buffer the press queries (set when the
            frame is recorded with the press on, else None).
        History: previous, before (V,) the last two skin results and predicted (V,) the
            inertial prediction, has_history whether previous / before hold frames; nearest
            (N,) int32 each muscle surface point's tracked skin vertex, press_nearest each bone
            press point's (None without the bone press).
    """

    def __init__(self, model):
        import warp as wp

        dev = model.device
        m, j, v = model.n_muscles, model.n_joints, model.n_vertices
        ms, mr = m * model.n_slices, m * (model.n_slices + 2)

        def empty(n, dtype):
            return wp.empty(n, dtype=dtype, device=dev)

        def zeros(n, dtype):
            return wp.zeros(n, dtype=dtype, device=dev)

        self.device = dev
        self.rot = zeros(j, wp.mat33)
        self.trans = zeros(j, wp.vec3)
        self.twist = zeros(j, float)
        self._motion_host = None
        if wp.get_device(dev).is_cpu:
            self._motion_host = (self.rot.numpy(), self.trans.numpy(), self.twist.numpy())
        self.sites = empty(model.n_line_sites, wp.vec3)
        self.curve_points = empty(ms, wp.vec3)
        self.curve_frames = empty(ms, wp.mat33)
        self.lengths = empty(m, float)
        self.end_t = empty(m, wp.vec3)
        self.end_u = empty(m, wp.vec3)
        self.slice_c = empty(ms, wp.vec3)
        self.slice_a0 = empty(ms, wp.vec3)
        self.slice_a1 = empty(ms, wp.vec3)
        self.area = empty(ms, float)
        self.rect_c = empty(mr, wp.vec3)
        self.rect_a = empty(mr, wp.vec3)
        self.rect_b = empty(mr, wp.vec3)
        self.curve_samples = [empty(model.n_curve_samples, wp.vec3) for _ in range(3)]
        self.scratch_c = empty(ms, wp.vec3)
        self.scratch_a0 = empty(ms, wp.vec3)
        self.scratch_a1 = empty(ms, wp.vec3)
        self.beta = zeros(m, float)
        self.volumes = zeros(m, float)
        self.skinned = zeros(v, wp.vec3)
        self.offsets = [zeros(v, wp.vec3) for _ in "ab"]
        self.target = zeros(v, wp.vec3)
        self.centroids = empty(model.n_faces, wp.vec3)
        self.area_vectors = empty(model.n_faces, wp.vec3)
        self.region_volumes = zeros(j, float)
        self.region_inv_denominators = zeros(j, float)
        self.crease_weights = zeros(v, float)
        self.volume_directions = [zeros(v, wp.vec3) for _ in range(2)]
        self.muscle_points = empty(model.n_muscle_points, wp.vec3)
        self.muscle_points_tracked = empty(model.n_muscle_points, wp.vec3)
        n_edges = len(model.muscle_edges) // 2
        self.edge_pushes = zeros(2 * n_edges, float)
        self.edge_directions = zeros(n_edges, wp.vec3)
        self.skin_normals = empty(v, wp.vec3)
        self.face_crosses = empty(model.n_faces, wp.vec3)
        self.bone_push = zeros(v, float)
        self.bone_spread = zeros(v, float)
        n_press = 0 if model.press_points is None else len(model.press_points)
        self.press_asked = zeros(n_press, wp.int32)
        self.press_asked_again = zeros(n_press, wp.int32)
        self._press_rest_nearest = None if n_press == 0 else model.press_rest_nearest
        self.press_nearest = None if n_press == 0 else wp.clone(model.press_rest_nearest)
        self.anchored = empty(v, wp.vec3)
        self.relax_buffers = [empty(v, wp.vec3) for _ in range(2)]
        self.previous = empty(v, wp.vec3)
        self.before = empty(v, wp.vec3)
        self.predicted = empty(v, wp.vec3)
        self.skin_mesh = None
        self._rest_nearest = model.rest_nearest
        self.nearest = wp.clone(model.rest_nearest)
        self.has_history = False

    def upload_motion(self, rotations: np.ndarray, translations: np.ndarray, twists) -> None:
        """Write this frame's motion: rotations (J, 3, 3), translations (J, 3), twists (J,)
        radians (float64, cast to float32; checked by the caller)."""
        if self._motion_host is None:
            self.rot.assign(rotations.astype(np.float32))
            self.trans.assign(translations.astype(np.float32))
            self.twist.assign(twists.astype(np.float32))
        else:  # CPU arrays: write through their host views, casting in place
            host_rot, host_trans, host_twist = self._motion_host
            host_rot[...] = rotations
            host_trans[...] = translations
            host_twist[...] = twists

    def reset(self) -> None:
        """Forget the previous frames: the next step has no inertia from the past, and the
        muscle and bone presses track the skin from where it was at rest."""
        import warp as wp

        self.has_history = False
        wp.copy(self.nearest, self._rest_nearest)
        if self.press_nearest is not None:
            wp.copy(self.press_nearest, self._press_rest_nearest)
