"""The kernel launches of one deformation frame over a `sim.deform_model.DeformModel` and its
`sim.deform_data.DeformData`, in the order of `sim.deform_kernels`.

Each function launches (or records, with `record=True`, for `wp.Launch.launch` every frame) one
stage. A recorded launch keeps the values it was given: `record_frame` bakes the step
parameters in, so a change of them needs a new recording (`sim.deformer.Deformer.params`).
"""

from __future__ import annotations

from sim.deform_model import (
    BONE_PLANES,
    BONE_PRESS_FACING,
    BONE_PRESS_OUTSIDE_FACING,
    BONE_PRESS_REACH,
    PRESS_PLANES,
)

#: Weight of the neighbours' mean in each offset smoothing step (`SimParams.offset_smoothing`).
OFFSET_SMOOTHING_RATE = 0.5
#: The share of a bone press push its ring of neighbours gets: on the john walk the sharp
#: folds are 0.74 % without the spreading, 0.61 % at 0.5 (LBS 0.45 %). One ring rather than
#: two (0.59 %): with two, the skin pushed out round the raised shoulder of mary's 170 degree
#: abduction let a deltoid point 11 mm out (6 mm with one).
PUSH_SHARE = 0.5
#: The share in the second pass (`launch_bone_press(again=True)`): none, the first pass has
#: spread its pushes (john walk: sharp folds 0.57 % with 0.5, 0.56 % with none; max walk
#: 0.85 / 0.84 %, self-intersecting pairs 690 / 677; the bones the same).
PUSH_SHARE_AGAIN = 0.0
#: Jacobi steps (rate 0.5) of smoothing of the skin's vertex normals along which the volume
#: restoration pushes (`_record_volume`). In a crease (the armpit of a hanging arm) the two
#: sides' own normals face each other, and pushing along them drove the sides through each
#: other; smoothed, both turn out of the crease. john walk: 498 -> 470 self-intersecting pairs
#: (LBS 407), sharp folds 0.40 -> 0.37 % (LBS 0.37 %); john run 722 -> 702, 0.72 -> 0.69 %
#: (LBS 657, 0.71 %); 12 steps 463 and 698 pairs, but the elbow's volume at 120 degrees, 0.934
#: of rest with none, is 0.932 with 6.
VOLUME_DIRECTION_STEPS = 6
#: The volume restoration pushes each vertex by its share of its regions' deficits times the
#: smoothstep of |n| from VOLUME_CREASE[0] to [1], n its smoothed normal
#: (`sim.deform_kernels.crease_weights`), and spreads each deficit over the weights that
#: leaves (`region_denominators`). In a crease the smoothed normals of the two sides cancel
#: (the self-intersecting armpit of john's walk: |n| 0.65-0.72 at the median, 0.88 over the
#: whole skin), and pushing there drove the arm's skin into the chest's. john walk: 470 -> 445
#: self-intersecting pairs; arms overhead 1338 -> 1221 (mary 1071 -> 988). A narrower band,
#: (0.5, 0.9): 447 and 1199, but max's sharp folds with the arms overhead 0.54 -> 0.82 %
#: (0.65 with this one). Not spread over what is left, a steeper weight kept the elbow at 120
#: degrees at 0.88 of its volume (0.93 wanted). (0, 0): every vertex its full share.
VOLUME_CREASE = (0.3, 1.0)
#: ... but no region's pushes grow by more than this factor (the elbow bent to 120 degrees
#: needs 1.19; the raised arm's shoulder, mostly crease, would take 1.8-2.1).
VOLUME_CREASE_GAIN = 1.25
#: Moves per frame of each muscle surface point's nearest skin vertex (`press_tracked`).
TRACK_STEPS = 8
#: A muscle surface point whose tracked skin vertex is this much (m) further than at rest asks the
#: skin's BVH for its closest point instead (`press_tracked`).
TRACK_SLACK = 0.005
#: ... and so does one less than this (m) under its vertex's tangent plane where a triangle of
#: that vertex is folded over (`press_tracked`). Before the ray check of folded points existed
#: it took john's sit from 14 mm of muscle out at the crotch to 5.6 mm; with that check the
#: deep poses measure the same without it (john's sit 0 mm either way).
TRACK_NEAR = 0.015
#: Muscle edges along a muscle at least this long (m) have their middle pressed under the skin
#: too (`sim.press_kernels.edge_pushes`): the rings are 1-3 cm apart at rest, but where the
#: press slides them along the muscle (the inside of a bent elbow) a 4 cm edge of the
#: brachioradialis came 11.6 mm out in its middle with both ends inside.
EDGE_CHECK_LENGTH = 0.02
#: Passes of that press per frame (the second starts from the first's result: one pass left the
#: adductor longus 7.6 mm out of the user scan's squat, two 3.2 mm).
EDGE_PASSES = 2
#: A bone press point whose tracked skin (`sim.press_kernels.bone_press_tracked`) is inside and
#: at least BONE_TRACK_NEAR (m) from it (the clearance, 1 mm, and a margin for nearer skin off
#: the tracked vertex's triangles), and no more than BONE_TRACK_SLACK (m) further than at
#: rest, asks the skin's BVH nothing. john, bench poses: 1 in 30 of the 14,172 points asks it
#: (a 5 mm slack: 1 in 9); the stage's requests 40 -> 9 ms a frame.
BONE_TRACK_NEAR = 0.0025
BONE_TRACK_SLACK = 0.01
#: Newton steps of the volume-keeping bulge factor (`sim.deform_kernels.bulge_factors`).
BULGE_NEWTON_STEPS = 4


def launch_action_lines(model, data, twist_share: float, record: bool = False):
    """The action lines, their slice frames and lengths (`sim.deform_kernels.action_lines`)."""
    import warp as wp

    from sim.deform_kernels import action_lines

    return wp.launch(
        action_lines,
        dim=model.n_muscles,
        inputs=[
            model.rest_sites,
            model.site_segments,
            model.site_offsets,
            data.rot,
            data.trans,
            model.seg_heads,
            model.seg_axes,
            model.seg_inv_len,
            data.twist,
            model.wrap_from,
            model.wrap_to,
            model.wrap_radius,
            model.fractions,
            model.start_t,
            model.start_u,
            model.end_t,
            model.end_u,
            float(twist_share),
            model.n_slices,
            model.curve_samples,
        ],
        outputs=[
            data.sites,
            data.curve_points,
            data.curve_frames,
            data.lengths,
            data.end_t,
            data.end_u,
            *data.curve_samples,
        ],
        device=model.device,
        record_cmd=record,
    )


def launch_bulge_factors(model, data, gain: float, min_area_scale: float, record: bool = False):
    """Each muscle's unbulged slices, volume and bulge factor (`bulge_factors`)."""
    import warp as wp

    from sim.deform_kernels import bulge_factors

    return wp.launch(
        bulge_factors,
        dim=model.n_muscles,
        inputs=[
            data.curve_points,
            data.curve_frames,
            data.sites,
            model.site_offsets,
            model.local_c,
            model.local_a0,
            model.local_a1,
            model.belly,
            model.rest_volumes,
            float(gain),
            float(min_area_scale),
            model.n_slices,
            BULGE_NEWTON_STEPS,
        ],
        outputs=[
            data.scratch_c,
            data.scratch_a0,
            data.scratch_a1,
            data.beta,
            data.volumes,
        ],
        device=model.device,
        record_cmd=record,
    )


def launch_region_volumes(model, data, x, record: bool = False) -> list:
    """The skin volume of every joint region of skin points x (`region_volumes`)."""
    import warp as wp

    from sim.deform_kernels import face_geometry, region_volumes

    faces = wp.launch(
        face_geometry,
        dim=model.n_faces,
        inputs=[x, model.faces],
        outputs=[data.centroids, data.area_vectors],
        device=model.device,
        record_cmd=record,
    )
    volumes = wp.launch(
        region_volumes,
        dim=model.n_joints,
        inputs=[
            data.centroids,
            data.area_vectors,
            *model.region,
            data.rot,
            data.trans,
            model.seg_heads,
        ],
        outputs=[data.region_volumes],
        device=model.device,
        record_cmd=record,
    )
    return [faces, volumes]


def launch_bone_clearance(model, data, skin, record: bool = False) -> list:
    """The bone clearance of skin points `skin`, in place (none without bone planes)."""
    import warp as wp

    from sim.press_kernels import bone_clearance

    if model.bone_active is None:
        return []
    return [
        wp.launch(
            bone_clearance,
            dim=len(model.bone_active),
            inputs=[
                model.bone_active,
                model.bone_points,
                model.bone_normals,
                model.bone_point_segments,
                data.rot,
                data.trans,
                model.bone_slots,
                model.bone_limit,
                BONE_PLANES,
            ],
            outputs=[skin],
            device=model.device,
            record_cmd=record,
        )
    ]


def launch_vertex_normals(model, data, skin, normals, record: bool = False) -> list:
    """The unit vertex normals of skin points `skin` into `normals` (V,): each triangle's cross
    product (`face_cross`, into `data.face_crosses`), then their sums per vertex."""
    import warp as wp

    from sim.press_kernels import face_cross, vertex_normals

    return [
        wp.launch(
            face_cross,
            dim=model.n_faces,
            inputs=[skin, model.faces],
            outputs=[data.face_crosses],
            device=model.device,
            record_cmd=record,
        ),
        wp.launch(
            vertex_normals,
            dim=model.n_vertices,
            inputs=[data.face_crosses, *model.vert_faces],
            outputs=[normals],
            device=model.device,
            record_cmd=record,
        ),
    ]


def skin_mesh_over(model, data, skin) -> None:
    """Build `data.skin_mesh` over the skin buffer `skin` (once). Its points are that buffer,
    refitted before the stages that query it (`Deformer.step`); the tree is built over the
    rest skin, copied into the buffer first, which keeps it shallow for the poses near rest."""
    import warp as wp

    if data.skin_mesh is None:
        wp.copy(skin, model.rest_skin)
        data.skin_mesh = wp.Mesh(points=skin, indices=model.faces)


def launch_bone_press(model, data, skin, again: bool = False, record: bool = False) -> list:
    """The bone press of skin points `skin`, in place (`sim.press_kernels.bone_press_requests`;
    none without press points): the skin's normals, the pushes the bones ask for, spread one
    ring (`PUSH_SHARE`), the pushes. `again`: a second pass, over the skin as the first left
    it (the mesh refitted in between), of the bone points that asked for a push (or were found
    outside) in the first, unspread (`PUSH_SHARE_AGAIN`): where the skin's normals are tilted
    from the way out (a fold, the top of a raised shoulder) one pass leaves it short (john,
    arms overhead: the arm bone 2.5 mm out after one pass, none after two)."""
    import warp as wp

    from sim.press_kernels import (
        apply_push,
        bone_press_requests,
        bone_press_tracked,
        spread_push,
    )

    if model.press_points is None:
        return []
    skin_mesh_over(model, data, skin)
    facing = [BONE_PRESS_REACH, BONE_PRESS_FACING, BONE_PRESS_OUTSIDE_FACING]
    moved = [model.press_points, model.press_point_normals, model.press_point_segments]
    moved += [data.rot, data.trans, model.press_point_clearance]
    if again:
        requests = wp.launch(
            bone_press_requests,
            dim=len(model.press_points),
            inputs=[
                *moved,
                data.skin_normals,
                model.faces,
                data.skin_mesh.id,
                *facing,
                data.press_asked,
            ],
            outputs=[data.bone_push, data.press_asked_again],
            device=model.device,
            record_cmd=record,
        )
    else:
        requests = wp.launch(
            bone_press_tracked,
            dim=len(model.press_points),
            inputs=[
                *moved,
                model.press_point_rest_depth,
                skin,
                data.skin_normals,
                model.faces,
                *model.neighbours,
                *model.vert_faces,
                data.skin_mesh.id,
                *facing,
                BONE_TRACK_NEAR,
                BONE_TRACK_SLACK,
                TRACK_STEPS,
                data.press_nearest,
            ],
            outputs=[data.bone_push, data.press_asked],
            device=model.device,
            record_cmd=record,
        )
    return [
        *launch_vertex_normals(model, data, skin, data.skin_normals, record),
        requests,
        wp.launch(
            spread_push,
            dim=model.n_vertices,
            inputs=[
                model.adjacency_offsets,
                model.adjacency,
                data.bone_push,
                PUSH_SHARE_AGAIN if again else PUSH_SHARE,
            ],
            outputs=[data.bone_spread],
            device=model.device,
            record_cmd=record,
        ),
        wp.launch(
            apply_push,
            dim=model.n_vertices,
            inputs=[data.skin_normals, data.bone_spread],
            outputs=[data.bone_push, skin],
            device=model.device,
            record_cmd=record,
        ),
    ]


def launch_muscle_surface(model, data, skin, press: bool, record: bool = False) -> list:
    """The skin normals and the muscle surfaces, pressed under the skin when `press` (the
    tracked press builds the skin's BVH over `skin`, copying the rest skin into it first; the
    press of the long edges' middles runs `EDGE_PASSES` times, from one of
    `data.muscle_points_tracked` and `data.muscle_points` into the other, ending in the
    latter)."""
    import warp as wp

    from sim.press_kernels import apply_edge_pushes, edge_pushes, muscle_surface, press_tracked

    normals = launch_vertex_normals(model, data, skin, data.skin_normals, record)
    # The press's passes alternate between the two buffers and end in data.muscle_points.
    buffers = [data.muscle_points, data.muscle_points_tracked]
    first = buffers[EDGE_PASSES % 2] if press else data.muscle_points
    surface = wp.launch(
        muscle_surface,
        dim=len(data.muscle_points),
        inputs=[
            data.slice_c,
            data.slice_a0,
            data.slice_a1,
            data.sites,
            model.site_offsets,
            model.ring_cos,
            model.ring_sin,
            skin,
            data.skin_normals,
            model.press_vertices,
            model.clearance,
            model.ring_links,
            model.ring_t,
            model.n_slices,
            model.n_rings,
            PRESS_PLANES,
            int(press),
        ],
        outputs=[first],
        device=model.device,
        record_cmd=record,
    )
    if not press:
        return [*normals, surface]
    skin_mesh_over(model, data, skin)
    tracked = wp.launch(
        press_tracked,
        dim=len(data.muscle_points),
        inputs=[
            skin,
            data.skin_normals,
            *model.neighbours,
            model.faces,
            data.face_crosses,
            *model.vert_faces,
            model.press_vertices,
            model.clearance,
            model.rest_distance,
            data.skin_mesh.id,
            TRACK_SLACK,
            TRACK_NEAR,
            PRESS_PLANES,
            TRACK_STEPS,
        ],
        outputs=[data.nearest, first],
        device=model.device,
        record_cmd=record,
    )
    edges = []
    per = model.n_muscle_points // model.n_muscles
    for k in range(EDGE_PASSES):
        source, target = buffers[(EDGE_PASSES - k) % 2], buffers[(EDGE_PASSES - k - 1) % 2]
        edges.append(
            wp.launch(
                edge_pushes,
                dim=len(data.edge_directions),
                inputs=[
                    source,
                    skin,
                    data.skin_normals,
                    *model.neighbours,
                    model.clearance,
                    data.nearest,
                    model.muscle_edges,
                    per,
                    EDGE_CHECK_LENGTH,
                    TRACK_STEPS,
                ],
                outputs=[data.edge_pushes, data.edge_directions],
                device=model.device,
                record_cmd=record,
            )
        )
        edges.append(
            wp.launch(
                apply_edge_pushes,
                dim=len(data.muscle_points),
                inputs=[
                    source,
                    data.edge_pushes,
                    data.edge_directions,
                    model.point_edge_offsets,
                    model.point_edges,
                    skin,
                    data.skin_normals,
                    *model.neighbours,
                    data.nearest,
                    data.skin_mesh.id,
                    TRACK_STEPS,
                ],
                outputs=[target],
                device=model.device,
                record_cmd=record,
            )
        )
    return [*normals, surface, tracked, *edges]


def _smoothing_step(model, data, vertices, source: int, rate: float):
    """A recorded `smooth_offsets` step over `vertices` from offsets buffer `source`."""
    import warp as wp

    from sim.deform_kernels import smooth_offsets

    return wp.launch(
        smooth_offsets,
        dim=len(vertices),
        inputs=[vertices, data.offsets[source], model.adjacency_offsets, model.adjacency, rate],
        outputs=[data.offsets[1 - source]],
        device=model.device,
        record_cmd=True,
    )


def launch_smoothing(model, data, steps: int, limit: float, leg_steps: int = 0) -> list:
    """Recorded launches of the offset smoothing (`SimParams.offset_smoothing`): offsets of
    the anchored skin from its linear blend skinning, at most `limit` (m,
    `SimParams.offset_limit`) long, `steps` Jacobi smoothing steps over the vertices it can
    change, `leg_steps` more over the legs' muscle-anchored skin (`model.leg_smooth_set`,
    `SimParams.leg_offset_smoothing`), and the targets skinned + smoothed offsets."""
    import warp as wp

    from sim.deform_kernels import compose_targets, skinning_offsets

    dev, n = model.device, len(model.smooth_set)
    launches = [
        wp.launch(
            skinning_offsets,
            dim=n,
            inputs=[
                model.smooth_set,
                data.target,
                model.rest_skin,
                model.lbs_indices,
                model.lbs_weights,
                data.rot,
                data.trans,
                model.lbs_count,
                limit,
            ],
            outputs=[data.skinned, data.offsets[0]],
            device=dev,
            record_cmd=True,
        )
    ]
    for k in range(steps):
        launches.append(
            _smoothing_step(model, data, model.smooth_set, k % 2, OFFSET_SMOOTHING_RATE)
        )
    if leg_steps > 0 and len(model.leg_smooth_set) > 0:
        # The leg steps read the other vertices' offsets from either buffer: copy them over.
        launches.append(_smoothing_step(model, data, model.smooth_set, steps % 2, 0.0))
        for k in range(steps + 1, steps + 1 + leg_steps):
            launches.append(
                _smoothing_step(model, data, model.leg_smooth_set, k % 2, OFFSET_SMOOTHING_RATE)
            )
        steps += 1 + leg_steps
    launches.append(
        wp.launch(
            compose_targets,
            dim=n,
            inputs=[model.smooth_set, data.skinned, data.offsets[steps % 2]],
            outputs=[data.target],
            device=dev,
            record_cmd=True,
        )
    )
    return launches


def _record_bulge(model, data, p) -> list:
    """The bulge stage: bulge factors, then the bulged slices and anchoring rectangles."""
    import warp as wp

    from sim.deform_kernels import bulge_slices

    dev = model.device
    bulge = [
        launch_bulge_factors(model, data, p.bulge_gain, p.min_area_scale, record=True),
        wp.launch(
            bulge_slices,
            dim=model.n_muscles * model.n_slices,
            inputs=[
                data.scratch_c,
                data.scratch_a0,
                data.scratch_a1,
                data.sites,
                model.site_offsets,
                model.box_scales,
                model.belly,
                data.beta,
                float(p.min_area_scale),
                float(model.anchors.end_box_fraction),
                model.n_slices,
            ],
            outputs=[
                data.slice_c,
                data.slice_a0,
                data.slice_a1,
                data.area,
                data.rect_c,
                data.rect_a,
                data.rect_b,
            ],
            device=dev,
            record_cmd=True,
        ),
    ]
    return bulge


def _record_anchor(model, data):
    """The anchoring of the skin (`anchor_skin`)."""
    import warp as wp

    from sim.deform_kernels import anchor_skin

    dev = model.device
    anchor = wp.launch(
        anchor_skin,
        dim=model.n_vertices,
        inputs=[
            model.anchor_kinds,
            model.anchor_indices,
            model.anchor_coords,
            model.anchor_weights,
            data.rot,
            data.trans,
            model.seg_heads,
            model.seg_axes,
            model.seg_inv_len,
            data.twist,
            data.rect_c,
            data.rect_a,
            data.rect_b,
            model.anchors.k_nearest,
            model.n_slices,
        ],
        outputs=[data.anchored],
        device=dev,
        record_cmd=True,
    )
    return anchor


def _record_relax(model, data, p, target) -> tuple[list, object]:
    """The inertial prediction (with inertia) and the Jacobi iterations from `target`; returns
    the launches and the buffer that holds the relaxed skin."""
    import warp as wp

    from sim.deform_kernels import predict_inertia, relax_springs

    dev = model.device
    relax = []
    use_inertia = p.inertia > 0.0
    if use_inertia:
        relax.append(
            wp.launch(
                predict_inertia,
                dim=model.n_vertices,
                inputs=[data.previous, data.before, float(1.0 - p.damping)],
                outputs=[data.predicted],
                device=dev,
                record_cmd=True,
            )
        )
    predicted = data.predicted if use_inertia else target
    current = target
    for it in range(p.iterations):
        out = data.relax_buffers[it % 2]
        relax.append(
            wp.launch(
                relax_springs,
                dim=len(model.active_sets[it]),
                inputs=[
                    model.active_sets[it],
                    current,
                    target,
                    predicted,
                    model.adjacency_offsets,
                    model.adjacency,
                    model.adjacency_rest_lengths,
                    float(p.edge_stiffness),
                    float(p.anchor_stiffness),
                    float(p.inertia),
                ],
                outputs=[out],
                device=dev,
                record_cmd=True,
            )
        )
        current = out
    return relax, current


def _launch_volume_directions(model, data) -> list:
    """Recorded launches of the volume restoration's directions: the vertex normals of the
    triangles' area vectors that `launch_region_volumes` left in `data.area_vectors` into
    `data.volume_directions[0]`, then `VOLUME_DIRECTION_STEPS` Jacobi smoothing steps between
    the two buffers (the result in [steps % 2])."""
    import warp as wp

    from sim.deform_kernels import smooth_offsets
    from sim.press_kernels import vertex_normals

    buffers = data.volume_directions
    launches = [
        wp.launch(
            vertex_normals,
            dim=model.n_vertices,
            inputs=[data.area_vectors, *model.vert_faces],
            outputs=[buffers[0]],
            device=model.device,
            record_cmd=True,
        )
    ]
    for k in range(VOLUME_DIRECTION_STEPS):
        launches.append(
            wp.launch(
                smooth_offsets,
                dim=model.n_vertices,
                inputs=[
                    model.all_vertices,
                    buffers[k % 2],
                    model.adjacency_offsets,
                    model.adjacency,
                    OFFSET_SMOOTHING_RATE,
                ],
                outputs=[buffers[1 - k % 2]],
                device=model.device,
                record_cmd=True,
            )
        )
    return launches


def _record_volume(model, data, p, current, target) -> tuple[list, object]:
    """The volume restoration of the relaxed skin `current` (none when off); returns the
    launches and the buffer that holds the skin after it."""
    import warp as wp

    from sim.deform_kernels import crease_weights, region_denominators, restore_volume

    dev = model.device
    volume = []
    if p.volume_restore > 0.0:
        volume = launch_region_volumes(model, data, current, record=True)
        volume += _launch_volume_directions(model, data)
        directions = data.volume_directions[VOLUME_DIRECTION_STEPS % 2]
        volume.append(
            wp.launch(
                crease_weights,
                dim=model.n_vertices,
                inputs=[directions, *VOLUME_CREASE],
                outputs=[data.crease_weights],
                device=dev,
                record_cmd=True,
            )
        )
        volume.append(
            wp.launch(
                region_denominators,
                dim=model.n_joints,
                inputs=[*model.region_vertices, data.crease_weights, VOLUME_CREASE_GAIN],
                outputs=[data.region_inv_denominators],
                device=dev,
                record_cmd=True,
            )
        )
        out = (
            data.relax_buffers[p.iterations % 2] if current is not target else data.relax_buffers[0]
        )
        volume.append(
            wp.launch(
                restore_volume,
                dim=model.n_vertices,
                inputs=[
                    current,
                    directions,
                    data.crease_weights,
                    *model.vert_region,
                    data.region_volumes,
                    model.rest_region_volumes,
                    data.region_inv_denominators,
                    float(p.volume_restore),
                ],
                outputs=[out],
                device=dev,
                record_cmd=True,
            )
        )
        current = out
    return volume, current


def record_frame(model, data, params) -> tuple[list, object]:
    """The frame's kernel launches with step parameters `params` (`sim.deformer.SimParams`),
    recorded (their arguments never change: the values of `params` are baked in and every
    buffer is allocated up front), as (stage name, launches) pairs in order, and the array that
    holds the final skin."""
    p = params
    bulge = _record_bulge(model, data, p)
    anchor = _record_anchor(model, data)
    # The relaxation's targets: the anchored skin, pushed off the bones, then smoothed (the
    # smoothing spreads the push around).
    smooth = launch_bone_clearance(model, data, data.target, record=True)
    if p.offset_smoothing > 0:
        smooth += launch_smoothing(
            model, data, p.offset_smoothing, p.offset_limit, p.leg_offset_smoothing
        )
    target = data.target if smooth else data.anchored
    relax, current = _record_relax(model, data, p, target)
    volume, current = _record_volume(model, data, p, current, target)
    stages = [
        ("action_lines", [launch_action_lines(model, data, p.twist_share, record=True)]),
        ("bulge", bulge),
        ("anchor", [anchor]),
        ("smooth", smooth),
        ("relax", relax),
        ("volume", volume),
        (
            "bones",
            launch_bone_clearance(model, data, current, record=True)
            + launch_bone_press(model, data, current, record=True),
        ),
        ("bones_again", launch_bone_press(model, data, current, again=True, record=True)),
        ("press", launch_muscle_surface(model, data, current, p.press_muscles, record=True)),
    ]
    return stages, current
