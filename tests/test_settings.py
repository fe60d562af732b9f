"""`--set name=value` parsing against the real parameter dataclasses."""

import pytest

from fitting.fit import FitParams
from scenes.errors import InputError
from sim.app.settings import apply_settings, parse_assignments


def test_values_take_each_fields_type():
    params = apply_settings(
        FitParams(),
        parse_assignments(
            [
                "fat_margin=0.005",
                "n_rays=32",
                "morph_method=iterative",
                "fit_bones_inside=no",
                "cross_scale_override=LeftUpLeg:0.8,RightUpLeg:0.9",
            ]
        ),
    )
    assert params.fat_margin == 0.005 and params.n_rays == 32
    assert params.morph_method == "iterative" and params.fit_bones_inside is False
    assert params.cross_scale_override == {"LeftUpLeg": 0.8, "RightUpLeg": 0.9}


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("nope=1", "unknown parameter; known: cross_ratio"),
        ("n_rays=many", "expected int"),
        ("fat_margin=-1", "fat_margin"),
        ("morph_method=magic", "morph_method"),
        ("fit_bones_inside=perhaps", "expected bool"),
        ("cross_scale_override=LeftUpLeg", "key:number"),
        ("anchoring.nope=1", "known: .*anchoring.blend_width"),
        ("anchoring.blend_width=wide", r"--set anchoring\.blend_width=wide: expected float"),
        ("anchoring.bone_weights=paint", "bone_weights"),
        ("anchoring.k_nearest=0", "k_nearest"),
    ],
)
def test_bad_settings_name_the_parameter(item, message):
    with pytest.raises(InputError, match=message):
        apply_settings(FitParams(), parse_assignments([item]))


def test_assignment_needs_an_equals_sign():
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_assignments(["fat_margin"])


def test_anchoring_parameters_are_set_through_their_dotted_names():
    params = apply_settings(
        FitParams(),
        parse_assignments(
            ["anchoring.blend_width=0.03", "anchoring.bone_weights=distance", "n_rays=24"]
        ),
    )
    assert params.anchoring.blend_width == 0.03 and params.anchoring.bone_weights == "distance"
    assert params.n_rays == 24 and params.anchoring.k_nearest == FitParams().anchoring.k_nearest
