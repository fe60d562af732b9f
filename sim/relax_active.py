"""Which skin vertices each Jacobi relaxation iteration can move (static, built once per model).

A skin vertex whose anchors all lie on one segment that moves rigidly every frame (a bone
anchor of a segment without spread twist, `sim.deform_model.TWIST_CHILDREN`) is carried rigidly with
that segment, and so is its anchored point. Its rest edges keep their rest lengths under that
motion, so the Jacobi update of `sim.deform_kernels.relax_springs` leaves it where it is as
long as all its neighbours are such vertices of the same segment and still at their anchored
points. A change therefore starts at the "seed" vertices (any other vertex, or a rigid one with
a neighbour of another segment) and spreads one edge ring per iteration: iteration k (1-based)
can move only the vertices within k - 1 edges of a seed. The others keep their anchored points,
exactly so in exact arithmetic; computed in float32 they would move by rounding only (~1e-7 m).

This holds without the inertia term; with it (a prediction from past frames) every vertex can
move, and the Deformer relaxes them all.
"""

from __future__ import annotations

import numpy as np

from fitting.anchoring import KIND_BONE


def rigid_labels(
    kinds: np.ndarray, indices: np.ndarray, weights: np.ndarray, bending_segments: np.ndarray
) -> np.ndarray:
    """(V,) int64: the segment that carries each vertex rigidly, or -1.

    Args:
        kinds, indices, weights: (V, K) anchor slots (`fitting.anchoring.Anchors`; weight 0 =
            unused slot, kind 0 = bone anchor on segment `indices`).
        bending_segments: segment indices whose points do not move rigidly (spread twist).
    """
    used = weights > 0.0
    bone = np.all((kinds == KIND_BONE) | ~used, axis=1) & np.any(used, axis=1)
    big = np.iinfo(np.int64).max
    seg = indices.astype(np.int64)
    lo = np.where(used, seg, big).min(axis=1)
    hi = np.where(used, seg, -1).max(axis=1)
    labels = np.where(bone & (lo == hi), lo, -1)
    labels[np.isin(labels, np.asarray(bending_segments, dtype=np.int64))] = -1
    return labels


def skinning_labels(lbs_indices: np.ndarray, lbs_weights: np.ndarray) -> np.ndarray:
    """(V,) int64: the one segment a vertex's skinning weights (V, K) put all their weight on
    (weights below 1e-6 ignored), or -1 where several share it."""
    used = np.asarray(lbs_weights) > 1e-6
    seg = np.asarray(lbs_indices).astype(np.int64)
    big = np.iinfo(np.int64).max
    lo = np.where(used, seg, big).min(axis=1)
    hi = np.where(used, seg, -1).max(axis=1)
    return np.where(lo == hi, lo, -1)


def seed_distances(labels: np.ndarray, offsets: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(V,) int64 edge distance of each vertex to the nearest seed (0 for a seed; V for a
    vertex no seed reaches), by breadth-first search over the CSR adjacency."""
    n = len(labels)
    rows = np.repeat(np.arange(n), np.diff(offsets))
    cross = (labels[rows] < 0) | (labels[rows] != labels[neighbours])
    seeds = (labels < 0).copy()
    seeds[rows[cross]] = True
    dist = np.full(n, n, dtype=np.int64)
    dist[seeds] = 0
    frontier = seeds
    level = 0
    while frontier.any():
        level += 1
        reach = neighbours[frontier[rows]]  # every edge out of the frontier
        reach = reach[dist[reach] > level]
        dist[reach] = level
        frontier = np.zeros(n, dtype=bool)
        frontier[reach] = True
    return dist


def rigid_distances(
    kinds: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    offsets: np.ndarray,
    neighbours: np.ndarray,
    bending_segments: np.ndarray,
) -> np.ndarray:
    """(V,) int64 edge rings from each vertex to the nearest vertex that can deform (0 for
    those; `seed_distances` of `rigid_labels`). Arguments as for `rigid_labels` plus the
    skin's CSR adjacency (offsets (V+1,), neighbours (2E,))."""
    labels = rigid_labels(kinds, indices, weights, bending_segments)
    return seed_distances(labels, np.asarray(offsets, np.int64), np.asarray(neighbours, np.int64))


def active_sets(distances: np.ndarray, iterations: int) -> list[np.ndarray]:
    """The vertices iteration k = 1..iterations updates, from `rigid_distances`: a list of
    sorted (N_k,) int32 arrays, N_k non-decreasing in k (module docstring)."""
    return [np.flatnonzero(distances < k).astype(np.int32) for k in range(1, iterations + 1)]
