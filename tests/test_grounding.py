"""Clips stand on the floor (`sim.grounding`): the deformed skin of the CMU walk and run and of
a clip without root positions, in both drive modes. Heights in metres."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.bvh import read_bvh
from scenes.bvh_convert import STYLES, convert_clip
from scenes.mocap import WALK
from sim.app.api import prepare_clip
from sim.grounding import FloorStats, FloorTrack, vertical_correction

RUN = WALK.parent / "cmu_09_01_run.bvh"
#: The issue's bounds: never more than 5 mm below the floor, within 1 cm above on support.
BELOW, ABOVE = 0.005, 0.01


@pytest.fixture(scope="module")
def model(john_model):
    return john_model


@pytest.fixture(scope="module")
def poser_run(tmp_path_factory):
    """The CMU run with Poser names and no position channels at all (plays in place)."""
    path = tmp_path_factory.mktemp("bvh") / "run_poser.bvh"
    path.write_text(convert_clip(read_bvh(RUN), **STYLES["poser"]))
    return path


def _floor(clip) -> dict:
    points = clip.run(keep_points=True).skin_points
    stats = FloorStats(clip.driven.fps)
    for i, p in enumerate(points):
        stats.add(p, bool(clip.driven.support[i]))
    return stats.result()


@pytest.mark.parametrize("mode", ["kinematic", "tracked"])
@pytest.mark.parametrize("which", ["walk", "run", "poser_run"])
def test_feet_neither_sink_nor_float(model, poser_run, which, mode):
    path = {"walk": WALK, "run": RUN, "poser_run": poser_run}[which]
    clip = prepare_clip(model, path, mode=mode)
    floor = _floor(clip)
    assert floor["lowest_min_m"] >= -BELOW, floor
    assert floor["support_max_above_m"] <= ABOVE, floor
    if which == "poser_run":
        # In place: a foot on the floor on every frame, and the supporting foot slides
        # backwards at running speed (reported, not hidden).
        assert "every frame" in clip.driven.grounding["grounding"]
        assert floor["lowest_max_m"] <= ABOVE
        assert floor["sliding_median_mps"] > 2.0
    else:
        assert "support frames" in clip.driven.grounding["grounding"]
        assert floor["sliding_median_mps"] < 0.3
    if which == "run":
        # Flight phases keep the mocap's arc: the lowest point rises well above the floor.
        assert floor["lowest_max_m"] > 0.05 and floor["support_fraction"] < 0.7


def test_vertical_correction_keeps_flight_arcs():
    """Support frames are put on the floor; between them the shift is interpolated and only
    raised where a point would go below the floor."""
    heights = np.array([0.03, 0.03, 0.10, 0.20, 0.10, -0.02, -0.02])
    support = np.array([True, True, False, False, False, True, True])
    track = FloorTrack(heights, np.zeros(7, int), np.zeros((7, 3)), support)
    shift = vertical_correction(track, in_place=False)
    np.testing.assert_allclose(shift[[0, 1, 5, 6]], [-0.03, -0.03, 0.02, 0.02])
    np.testing.assert_allclose(shift[2:5], [-0.0175, -0.005, 0.0075])
    assert np.all(heights + shift >= -1e-12)
    np.testing.assert_allclose(vertical_correction(track, in_place=True), -heights)
    none = FloorTrack(heights, np.zeros(7, int), np.zeros((7, 3)), np.zeros(7, bool))
    np.testing.assert_allclose(vertical_correction(none, False), np.full(7, 0.02))


def test_floor_stats_measure_sliding():
    """A two-vertex 'foot' sliding at 0.5 m/s on the floor, then lifted."""
    stats = FloorStats(fps=10.0)
    for f in range(5):
        stats.add(np.array([[0.05 * f, 0.0, 0.0], [0.0, 0.0, 0.5]]), support=f < 4)
    out = stats.result()
    assert out["sliding_median_mps"] == pytest.approx(0.5)
    assert out["support_fraction"] == pytest.approx(0.8)
    assert out["lowest_min_m"] == 0.0 and out["frames_below_5mm"] == 0.0
