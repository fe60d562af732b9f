"""The per-frame loop of a deformation, in one place: step the `sim.deformer.Deformer`, check
the frame for NaN or inf (`sim.drive.SimulationDiverged` naming the frame and the part), hand
it to the caller, then write it as a USD frame."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np

from sim.drive import SimulationDiverged


def check_frame(state, frame: int, model) -> None:
    """Raise `sim.drive.SimulationDiverged` naming the frame and the part (skin vertex or
    muscle) if the deformed `state` holds a NaN or inf."""
    for name, values, labels in (
        ("skin", state.skin_points, None),
        ("muscle slices", state.slice_axes, model.muscle_names),
        ("muscle centres", state.slice_centres, model.muscle_names),
    ):
        bad = ~np.isfinite(values)
        if bad.any():
            where = np.argwhere(bad)[0]
            part = (
                f"{name} vertex {where[0]}" if labels is None else f"{name} of {labels[where[0]]}"
            )
            raise SimulationDiverged(f"frame {frame}: NaN or inf in the {part}", frame, part)


def write_state(writer, static, frame: int, state) -> None:
    """Write one `sim.deformer.DeformState` as USD frame `frame`: skin points, the muscle
    surfaces (bulged and pressed under the skin), and each segment's bone transform."""
    writer.write_frame(
        frame,
        state.skin_points,
        muscle_points=state.muscle_points,
        segment_xforms=static.segment_xforms_from_motion(
            state.segment_rotations, state.segment_translations
        ),
    )


def deformed_frames(
    deformer,
    model,
    clip,
    writer=None,
    static=None,
    lap: Callable[[str], None] | None = None,
) -> Iterator[tuple[int, object, float]]:
    """Deform every frame of the `DrivenClip` `clip`: yields (row, `DeformState`, seconds of
    `deformer.step`) after the frame is checked (`check_frame`, clip frame numbers), and writes
    the frame to `writer` (an `exports.usd_writer.UsdAnimationWriter` with its `static`) once
    the caller is done with it. `lap(name)`, when given, is called after the step ("deform")
    and after the write ("write"), for the caller's stage timings."""
    for i in range(clip.n_frames):
        start = time.perf_counter()
        state = deformer.step(clip.rotations[i], clip.translations[i])
        seconds = time.perf_counter() - start
        check_frame(state, clip.first_frame + i, model)
        if lap is not None:
            lap("deform")
        yield i, state, seconds
        if writer is not None:
            write_state(writer, static, clip.first_frame + i, state)
            if lap is not None:
                lap("write")
