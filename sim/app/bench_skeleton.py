"""Accuracy and speed of the automatic skeleton (`scenes.autorig`) on scans with known joints.

Each case is a MakeHuman body (a built-in or macros drawn from a seed) posed in an A- or
T-pose with the template's weights, re-tessellated so no vertex or face matches the template
("decimated": quadric decimation of the template to N vertices; "remeshed": Loop subdivision
then decimation to N), jittered along the normals (`NOISE_M`), converted to centimetres or
millimetres and to Y up (faces +Z) or Z up (faces -Y), and written as an OBJ. Its true joints
are the template's rig heads posed by forward kinematics. `anatomorph skeleton` / `fit
--skin` then see only the OBJ.

`python -m sim.app.bench_skeleton [OUT] [--no-fit] [--lbs-only]` prints the accuracy table of
`CASES` (scans kept in OUT, default out/bench_skeleton) and the skinning comparison;
`anatomorph bench skeleton` times `BENCH_CASE` against the targets.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fitting.fit import FitParams, fit_body
from scenes import makehuman as mh
from scenes.autorig import full_template, transfer_weights, vertex_normals
from scenes.body import (
    BUILTIN_BODIES,
    UNITS_M,
    auto_rig_user_body,
    builtin_body,
    edge_report,
    nearest_bone_weights,
)
from scenes.bvh import read_bvh
from scenes.mocap import WALK
from scenes.scan_frame import heading_rotation
from scenes.skeleton import JOINT_INDEX
from scenes.template_pose import T_POSE_ANGLES, posed_heads, template_rig
from sim.baselines import lbs_points, retargeted_to_segment_motion
from sim.metrics import edge_strain
from sim.retarget import retarget

#: Surface noise of the generated scans, metres (standard deviation along the normal).
NOISE_M = 0.001
#: Joint groups of the report.
JOINT_GROUPS: dict[str, tuple[str, ...]] = {
    "trunk, head": (
        "Hips", "LHipJoint", "RHipJoint", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    ),
    "arms": (
        "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
        "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    ),
    "hands": (
        "LeftFingerBase", "LeftHandIndex1", "LThumb",
        "RightFingerBase", "RightHandIndex1", "RThumb",
    ),
    "legs": (
        "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
        "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    ),
}  # fmt: skip
#: The default cases: (body, pose, topology, vertices, unit, up[, turn about the vertical, deg]).
CASES: tuple[tuple, ...] = (
    ("john", "A", "decimated", 5000, "cm", "Y"),
    ("mary", "T", "remeshed", 50000, "mm", "Z"),
    ("max", "A", "remeshed", 50000, "cm", "Z"),
    ("eric", "T", "decimated", 5000, "mm", "Y"),
    ("random:1", "A", "remeshed", 50000, "mm", "Y"),
    ("random:2", "T", "decimated", 5000, "cm", "Z"),
    ("random:3", "T", "remeshed", 50000, "cm", "Y"),
    ("random:4", "A", "decimated", 5000, "mm", "Z"),
    ("random:5", "A", "decimated", 5000, "cm", "Z", 20.0),
    ("random:6", "T", "remeshed", 50000, "mm", "Y", -15.0),
)


@dataclass
class Scan:
    """A generated scan: the file, its true joints and landmarks (canonical metres)."""

    path: Path
    heads: np.ndarray
    landmarks: dict[str, np.ndarray]
    vertices: int
    label: str


def random_macros(seed: int) -> dict[str, float]:
    """Adult macros drawn uniformly: age 25-60 years, height 0.05-0.85 (about 1.45-2.2 m;
    MakeHuman's tallest, 2.45 m, is beyond a person's 2.3), the others over their whole range."""
    rng = np.random.default_rng(seed)
    m = {k: float(rng.uniform(0.0, 1.0)) for k in ("gender", "muscle", "weight")}
    m["height"] = float(rng.uniform(0.05, 0.85))
    m["age"] = float(rng.uniform(0.5, 0.77))
    m["proportions"] = float(rng.uniform(0.3, 1.0))
    return m


def retessellate(
    vertices: np.ndarray, faces: np.ndarray, topology: str, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """A watertight re-tessellation with about `count` vertices (`fast_simplification`;
    decimation settings are tried in turn until the result is manifold)."""
    import fast_simplification
    import trimesh

    v, f = np.array(vertices, dtype=np.float64), np.array(faces, dtype=np.int32)
    if topology == "remeshed":
        v, f = trimesh.remesh.subdivide_loop(v, f, iterations=1 if count < 4 * len(v) else 2)
        v, f = np.array(v, dtype=np.float64), np.array(f, dtype=np.int32)
    elif topology != "decimated":
        raise ValueError(f"topology: expected decimated or remeshed, got {topology!r}")
    for agg in (7, 5, 3, 2):
        out_v, out_f = fast_simplification.simplify(v, f, target_count=2 * count - 4, agg=agg)
        rep = edge_report(out_f)
        if not (rep["boundary_edges"] or rep["nonmanifold_edges"] or rep["misoriented_edges"]):
            return np.asarray(out_v, dtype=np.float64), np.asarray(out_f, dtype=np.int64)
    raise RuntimeError(f"could not decimate to {count} vertices and stay manifold")


def make_scan(
    folder: Path,
    body: str,
    pose: str,
    topology: str,
    count: int,
    unit: str,
    up: str,
    turn_deg: float = 0.0,
    seed: int = 0,
) -> Scan:
    """Write one case as an OBJ under `folder`, turned by `turn_deg` about the vertical;
    returns it with its true joints (in the file's axes, metres)."""
    import trimesh

    if body.startswith("random:"):
        macros = random_macros(int(body.split(":")[1]))
    else:
        macros = BUILTIN_BODIES[body]["macros"]
    macros = mh.resolve_macros(macros)
    angles = dict(T_POSE_ANGLES) if pose == "T" else {}
    rig = template_rig()
    nb = rig.body_count
    rows, rest_heads = full_template(macros, angles)
    heads = posed_heads(rest_heads, angles)
    turn = heading_rotation(np.radians(turn_deg))
    rows, heads = rows @ turn.T, heads @ turn.T
    asset = mh.load_asset()
    landmarks = {g: rows[r].mean(axis=0) for g, r in asset.joint_groups.items()}
    v, f = retessellate(rows[:nb], rig.faces, topology, count)
    rng = np.random.default_rng(seed)
    v = v + vertex_normals(v, f) * rng.normal(0.0, NOISE_M, (len(v), 1))
    file_v = v / UNITS_M[unit]
    if up == "Y":  # canonical (x, y, z) -> Y up, faces +Z: (x, z, -y)
        file_v = np.stack([file_v[:, 0], file_v[:, 2], -file_v[:, 1]], axis=1)
    folder.mkdir(parents=True, exist_ok=True)
    label = f"{body} {pose}-pose {topology} {len(v) // 1000}k {unit} {up}-up"
    stem = f"{body.replace(':', '')}_{pose}_{topology}_{count}_{unit}_{up}"
    if turn_deg:
        label += f" turned {turn_deg:g} deg"
        stem += f"_turn{turn_deg:g}"
    path = folder / f"{stem}.obj"
    trimesh.Trimesh(file_v, f, process=False).export(path)
    return Scan(path, heads, landmarks, len(v), label)


def joint_errors_cm(scan: Scan, found, frame) -> dict[str, np.ndarray]:
    """Per group, the joint errors (cm) of a found `Body` against the scan's truth; `frame`
    (the `ScanFrame` found) turns the found points back by its heading, into the truth's
    axes (the file's)."""

    heads = frame.axes_from_canonical(found.skeleton.heads)
    err = np.linalg.norm(heads - scan.heads, axis=1) * 100.0
    out = {g: err[[JOINT_INDEX[n] for n in names]] for g, names in JOINT_GROUPS.items()}
    digits = sorted(k for k in scan.landmarks if "finger" in k or "toe-" in k)
    out["digit landmarks"] = np.array(
        [
            100.0
            * np.linalg.norm(frame.axes_from_canonical(found.landmarks[k]) - scan.landmarks[k])
            for k in digits
        ]
    )
    return out


def run_case(scan: Scan, fit: bool = True) -> dict:
    """Rig (and fit) one scan; errors, bone vertices inside, seconds."""

    t0 = time.perf_counter()
    body, report = auto_rig_user_body(scan.path)
    t_rig = time.perf_counter() - t0
    row = {"case": scan.label, "vertices": scan.vertices, "rig_s": t_rig}
    errs = joint_errors_cm(scan, body, report.scan_frame)
    row["groups"] = {g: (float(e.mean()), float(e.max())) for g, e in errs.items()}
    joints = np.concatenate([errs[g] for g in JOINT_GROUPS])
    row["mean_cm"], row["max_cm"] = float(joints.mean()), float(joints.max())
    if fit:
        t1 = time.perf_counter()
        model = fit_body(body, FitParams())
        row["fit_s"] = time.perf_counter() - t1
        row["total_s"] = time.perf_counter() - t0
        row["bone_inside"] = float(model.metadata["criteria"]["bone_vertices_in_skin"]["fraction"])
    return row


GROUP_NAMES = (*JOINT_GROUPS, "digit landmarks")


def table_head() -> str:
    """The accuracy table's header lines (Markdown)."""
    head = ["case", *GROUP_NAMES, "all joints", "bones in", "rig s", "rig+fit s"]
    return "| " + " | ".join(head) + " |\n" + "|" + "---|" * len(head)


def table_line(r: dict) -> str:
    """One case of the accuracy table: joint error mean / max (cm) per group, then totals."""
    cells = [r["case"]]
    cells += [f"{r['groups'][g][0]:.2f} / {r['groups'][g][1]:.2f}" for g in GROUP_NAMES]
    cells.append(f"{r['mean_cm']:.2f} / {r['max_cm']:.2f}")
    cells.append(f"{100 * r['bone_inside']:.2f} %" if "bone_inside" in r else "-")
    cells.append(f"{r['rig_s']:.1f}")
    cells.append(f"{r['total_s']:.1f}" if "total_s" in r else "-")
    return "| " + " | ".join(cells) + " |"


def summary_line(rows: list[dict]) -> str:
    """Over all cases: mean and worst joint error, lowest bones-inside share."""
    means = [r["mean_cm"] for r in rows]
    line = f"all cases: mean joint error {np.mean(means):.2f} cm, worst joint "
    line += f"{max(r['max_cm'] for r in rows):.2f} cm"
    inside = [r["bone_inside"] for r in rows if "bone_inside" in r]
    if inside:
        line += f", bone vertices inside the skin {100 * min(inside):.2f} % at least"
    return line + " (joint errors in cm, mean / max per group)"


def bench_skeleton(folder: Path, cases=CASES, fit: bool = True, echo=None) -> list[dict]:
    """Generate and run `cases`; returns the rows (see `run_case`), each also handed to
    `echo` as a table line when given."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, case in enumerate(cases):
        scan = make_scan(folder, *case, seed=i)
        rows.append(run_case(scan, fit=fit))
        if echo:
            echo(table_line(rows[-1]))
    return rows


#: The clip and frames of the skinning comparison, and its target (strain ratio).
LBS_CLIP = WALK
LBS_FRAMES = (1, 121)
TARGET_LBS_RATIO = 1.10


def lbs_strain(body, clip: Path = LBS_CLIP, frames: tuple[int, int] = LBS_FRAMES) -> float:
    """RMS edge strain of usd-core LBS with `body`'s own weights, the clip retargeted onto
    `body`'s own skeleton (`sim.metrics.edge_strain`, unitless)."""

    motion = retarget(read_bvh(clip), body.skeleton).slice(*frames)
    rotations, translations = retargeted_to_segment_motion(motion)
    points = lbs_points(body, rotations, translations)
    return edge_strain(points, body.vertices, body.faces)["rms"]


def lbs_comparison(folder: Path, body: str = "john", count: int = 5000) -> dict:
    """LBS strain on a decimated built-in body with the transferred weights, against the
    built-in body's own painted weights (its own 13,380-vertex mesh and skeleton), against
    those weights put on the same decimated mesh exactly (closest points of the true template
    surface: what a perfect transfer gives at that resolution) and against the nearest-bone
    fallback, all on the same clip. Ratios are to the built-in's own strain."""

    scan = make_scan(folder, body, "A", "decimated", count, "cm", "Y")
    found, report = auto_rig_user_body(scan.path)
    own = lbs_strain(builtin_body(body))
    transferred = lbs_strain(found)
    rig = template_rig()
    truth, _ = full_template(mh.resolve_macros(BUILTIN_BODIES[body]["macros"]), {})
    in_file_axes = report.scan_frame.axes_from_canonical(found.vertices)
    idx, w = transfer_weights(
        truth[: rig.body_count], rig.faces, rig.weights[: rig.body_count], in_file_axes
    )
    exact = lbs_strain(replace(found, lbs_indices=idx, lbs_weights=w))
    idx, w = nearest_bone_weights(found.vertices, found.skeleton)
    fallback = lbs_strain(replace(found, lbs_indices=idx, lbs_weights=w, lbs_painted=False))
    return {
        "case": scan.label,
        "own_rms": own,
        "transferred_rms": transferred,
        "exact_rms": exact,
        "fallback_rms": fallback,
        "ratio": transferred / own,
        "exact_ratio": exact / own,
    }


def lbs_line(r: dict) -> str:
    """One line of the skinning comparison."""
    return (
        f"{r['case']}: transferred {r['transferred_rms']:.4f} ({r['ratio']:.3f} x the built-in's "
        f"own {r['own_rms']:.4f}; target <= {TARGET_LBS_RATIO}), painted weights put exactly "
        f"on the same mesh {r['exact_rms']:.4f} ({r['exact_ratio']:.3f} x), nearest-bone "
        f"fallback {r['fallback_rms']:.4f}"
    )


#: The timed case of `anatomorph bench skeleton` and its targets.
BENCH_CASE = ("random:1", "T", "remeshed", 50000, "mm", "Y")
TARGET_TOTAL_MS = 30_000.0
TARGET_MEAN_CM, TARGET_MAX_CM, TARGET_BONES_INSIDE = 1.5, 3.0, 98.0


def bench_rows(repeats: int, row) -> dict:
    """`anatomorph bench skeleton`: `BENCH_CASE` written to a temporary folder, then rigged
    and fitted once untimed (warm) and `repeats` times; medians against the targets."""

    with tempfile.TemporaryDirectory() as tmp:
        scan = make_scan(Path(tmp), *BENCH_CASE)
        run_case(scan)
        runs = [run_case(scan) for _ in range(max(1, repeats))]
    med = {k: statistics.median(r[k] for r in runs) for k in ("rig_s", "total_s", "fit_s")}
    last = runs[-1]
    rows = [
        row("automatic skeleton (frame, coarse, register, transfer)", "ms", 1e3 * med["rig_s"]),
        row("fit of the rigged scan", "ms", 1e3 * med["fit_s"]),
        row(
            "whole automatic fit, 50k-vertex scan",
            "ms",
            1e3 * med["total_s"],
            TARGET_TOTAL_MS,
            "<=",
        ),
        row("mean joint error", "cm", last["mean_cm"], TARGET_MEAN_CM, "<="),
        row("worst joint error", "cm", last["max_cm"], TARGET_MAX_CM, "<="),
        row(
            "bone vertices inside the skin",
            "%",
            100 * last["bone_inside"],
            TARGET_BONES_INSIDE,
            ">=",
        ),
    ]
    note = f"{scan.label}, {scan.vertices} vertices, noise {1000 * NOISE_M:g} mm"
    return {"rows": rows, "details": {"case": last}, "notes": [note]}


if __name__ == "__main__":
    import sys

    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    out = Path(args[0] if args else "out/bench_skeleton")
    if "--lbs-only" not in sys.argv:
        print(table_head(), flush=True)
        fit = "--no-fit" not in sys.argv
        rows = bench_skeleton(out, fit=fit, echo=lambda t: print(t, flush=True))
        print(summary_line(rows))
    print(f"LBS on the walk, frames {LBS_FRAMES[0]}:{LBS_FRAMES[1]}, RMS edge strain:")
    for count in (5000, 10000):
        print(lbs_line(lbs_comparison(out, count=count)), flush=True)
