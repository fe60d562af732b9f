"""Which vertices each Jacobi iteration can move (`sim.relax_active`), on small graphs whose
answer is known by hand. The check on the real body (skipping them changes nothing but
rounding) is in tests/test_deformer.py."""

from __future__ import annotations

import numpy as np

from sim.relax_active import active_sets, rigid_distances, rigid_labels, seed_distances

BONE, MUSCLE = 0, 1


def _path(n: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of the path 0 - 1 - ... - n-1."""
    rows = [[j for j in (i - 1, i + 1) if 0 <= j < n] for i in range(n)]
    offsets = np.concatenate([[0], np.cumsum([len(r) for r in rows])])
    return offsets, np.concatenate(rows)


def _slots(segments, kinds=None, weights=None):
    seg = np.asarray(segments, dtype=np.int64).reshape(len(segments), -1)
    k = np.zeros_like(seg) if kinds is None else np.asarray(kinds).reshape(seg.shape)
    w = np.ones(seg.shape) if weights is None else np.asarray(weights, float).reshape(seg.shape)
    return k, seg, w


def test_labels_need_one_rigid_segment_in_every_used_slot():
    kinds, seg, w = _slots(
        [[2, 2], [2, 3], [2, 3], [4, 4], [2, 2]],
        kinds=[[BONE, BONE], [BONE, BONE], [BONE, BONE], [BONE, BONE], [BONE, MUSCLE]],
        weights=[[1, 1], [1, 1], [1, 0], [1, 1], [1, 1]],
    )
    labels = rigid_labels(kinds, seg, w, bending_segments=np.array([4]))
    # same segment; two segments; the other slot unused; a bending segment; a muscle part.
    assert labels.tolist() == [2, -1, 2, -1, -1]


def test_distances_and_sets_grow_one_ring_per_iteration_from_a_muscle_vertex():
    offsets, neighbours = _path(10)
    kinds, seg, w = _slots([[2]] * 10)
    kinds[0, 0] = MUSCLE
    labels = rigid_labels(kinds, seg, w, np.array([], dtype=np.int64))
    # Vertex 1 is a seed too: its edge to the muscle vertex changes length in the first step.
    assert seed_distances(labels, offsets, neighbours).tolist() == [0, *range(9)]
    rings = rigid_distances(kinds, seg, w, offsets, neighbours, np.array([], dtype=np.int64))
    sets = active_sets(rings, 3)
    assert [s.tolist() for s in sets] == [[0, 1], [0, 1, 2], [0, 1, 2, 3]]
    assert all(s.dtype == np.int32 for s in sets)


def test_a_seam_between_two_segments_seeds_both_sides():
    offsets, neighbours = _path(10)
    kinds, seg, w = _slots([[1]] * 5 + [[2]] * 5)
    labels = rigid_labels(kinds, seg, w, np.array([], dtype=np.int64))
    assert seed_distances(labels, offsets, neighbours).tolist() == [4, 3, 2, 1, 0, 0, 1, 2, 3, 4]


def test_a_bending_segment_makes_every_vertex_active_and_no_seed_means_none():
    offsets, neighbours = _path(6)
    kinds, seg, w = _slots([[3]] * 6)
    bending = active_sets(rigid_distances(kinds, seg, w, offsets, neighbours, np.array([3])), 2)
    assert [len(s) for s in bending] == [6, 6]
    none = np.array([], dtype=np.int64)
    rigid = active_sets(rigid_distances(kinds, seg, w, offsets, neighbours, none), 2)
    assert [len(s) for s in rigid] == [0, 0]
