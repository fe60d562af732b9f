"""`--set name=value` parsing against the real parameter dataclasses."""

import pytest

from fitting.fit import FitParams
from scenes.errors import InputError
from sim.commands.settings import apply_settings, parse_assignments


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
    ],
)
def test_bad_settings_name_the_parameter(item, message):
    with pytest.raises(InputError, match=message):
        apply_settings(FitParams(), parse_assignments([item]))


def test_assignment_needs_an_equals_sign():
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_assignments(["fat_margin"])
