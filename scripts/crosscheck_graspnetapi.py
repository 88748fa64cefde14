"""Cross-check our GraspNet evaluator against graspnetAPI's ``eval_grasp`` on the same grasps.

graspnetAPI (PyPI ``graspnetAPI`` 1.2.11, with its vendored dex-net) is an *optional oracle*, never a
dependency of e3grasp: install it in a separate virtual environment (recipe below) and pass that
environment's python with ``--oracle-python``. This script then

1. builds the toy scene of ../shared/research/eval-anchors.md §9: a 0.04 × 0.06 × 0.10 m box standing
   on graspnetAPI's table block, the camera 0.5 m above looking down;
2. writes the box as a dex-net model (``box.obj`` + ``box.sdf``: exact box SDF on a 2 mm grid with
   5 cells of padding, plus 2 µm noise, without which dex-net's quadratic contact refinement fails on
   flat faces), its 8 mm-voxelised model points, the pose, the table points and the grasps;
3. runs graspnetAPI's ``eval_grasp`` on every grasp alone (so NMS and top-k play no part) and on the
   whole random set (AP as its ``eval_scene`` computes it), in the oracle interpreter;
4. runs our ``training.eval.view_eval.evaluate_view`` on the same grasps (dense 1 mm surface points
   as the object model, the same 8 mm points and table), and prints one JSON object comparing the
   force-closure qualities and the collision/empty verdicts, with every disagreement listed;
5. also scores both against the exact answer for a box (jaw line ∩ box by slab intersection, the
   faces' normals), which says which side of a disagreement is geometrically right.

Known, documented sources of disagreement: dex-net smooths contact normals over 1.5 SDF cells (so
contacts within ~3 mm of an edge may score better there) and refines contacts on the SDF grid.

Oracle environment (Python 3.11; see eval-anchors.md §7)::

    python3 -m venv /tmp/gapi && /tmp/gapi/bin/pip install numpy==1.26.4 scipy transforms3d==0.4.2 \\
        open3d autolab_core==1.1.1 cvxopt scikit-image scikit-learn matplotlib ipython trimesh \\
        opencv-python-headless tqdm Pillow Cython
    /tmp/gapi/bin/pip install --no-build-isolation grasp_nms==1.0.2
    /tmp/gapi/bin/pip install --no-deps graspnetAPI==1.2.11
    .venv/bin/python scripts/crosscheck_graspnetapi.py --oracle-python /tmp/gapi/bin/python

(open3d needs the system library libusb-1.0.) The oracle side imports only numpy and graspnetAPI.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

BOX = (0.04, 0.06, 0.10)
SDF_CELL = 0.002
SDF_PADDING = 5
SDF_NOISE = 2e-6
MODEL_VOXEL = 0.008
MU_GRID = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


# ----------------------------------------------------------------------------- oracle side
def _oracle(workdir: Path) -> None:
    """Runs inside the graspnetAPI interpreter: evaluate the saved grasps, write oracle.json."""
    for alias, value in (("int", int), ("float", float), ("bool", bool)):
        if not hasattr(np, alias):  # the vendored dex-net still uses the removed numpy aliases
            setattr(np, alias, value)
    from graspnetAPI import GraspGroup
    from graspnetAPI.utils.config import get_config
    from graspnetAPI.utils.eval_utils import eval_grasp, load_dexnet_model

    case = np.load(workdir / "case.npz")
    model = case["model_voxels"]
    pose = case["pose"]
    table = case["table"]
    dexnet = load_dexnet_model(str(workdir / "box"))
    config = get_config()

    def run(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        grasps, scores, collisions = eval_grasp(
            GraspGroup(rows), [model], [dexnet], [pose], config, table=table, voxel_size=MODEL_VOXEL, TOP_K=50
        )
        return np.asarray(grasps[0]).reshape(-1, 17), np.asarray(scores[0]), np.asarray(collisions[0])

    qualities, failed_checks = [], []
    for row in case["single"]:
        _, scores, collisions = run(row[None])
        qualities.append(float(scores[0]) if len(scores) else float("nan"))
        failed_checks.append(bool(collisions[0]) if len(collisions) else False)
    kept, scores, _ = run(case["group"])
    order = np.argsort(-kept[:, 0], kind="stable")
    ranked = scores[order]
    precision = np.zeros((50, len(MU_GRID)))
    for j, mu in enumerate(MU_GRID):
        for k in range(50):
            top = ranked[: k + 1]
            precision[k, j] = np.sum((top <= mu) & (top > 0)) / (k + 1)
    (workdir / "oracle.json").write_text(
        json.dumps(
            {
                "qualities": qualities,
                "failed_checks": failed_checks,
                "group_evaluated": len(kept),
                "group_ap_per_mu": precision.mean(axis=0).tolist(),
            }
        )
    )


# ----------------------------------------------------------------------------- our side
def _box_sdf(size: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance of a centred box on a grid; returns (origin, values (nx, ny, nz))."""
    half = np.asarray(size) / 2
    origin = -half - SDF_PADDING * SDF_CELL
    dims = np.ceil((2 * half + 2 * SDF_PADDING * SDF_CELL) / SDF_CELL).astype(int) + 1
    axes = [origin[k] + SDF_CELL * np.arange(dims[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    q = np.abs(grid) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return origin, outside + inside


def _write_dexnet_box(workdir: Path, rng: np.random.Generator) -> None:
    hx, hy, hz = np.asarray(BOX) / 2
    corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    # 12 outward-wound triangles over the corner indices (bit 2 = x, bit 1 = y, bit 0 = z).
    faces = [
        (0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5),  # x = -h, x = +h
        (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),  # y = -h, y = +h
        (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3),  # z = -h, z = +h
    ]  # fmt: skip
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    (workdir / "box.obj").write_text("\n".join(lines) + "\n")
    origin, values = _box_sdf(BOX)
    values = values + rng.normal(0.0, SDF_NOISE, values.shape)
    nx, ny, nz = values.shape
    header = [f"{nx} {ny} {nz}", " ".join(f"{v:.6f}" for v in origin), f"{SDF_CELL:.6f}"]
    # dex-net's SdfFile reads x fastest, then y, then z.
    body = "\n".join(f"{v:.9f}" for v in values.transpose(2, 1, 0).reshape(-1))
    (workdir / "box.sdf").write_text("\n".join(header) + "\n" + body + "\n")


def _frames() -> tuple[np.ndarray, np.ndarray]:
    """(table → camera, box → table) for the camera 0.5 m above the table looking straight down."""
    cam_to_table = np.eye(4)
    cam_to_table[:3, :3] = np.diag([1.0, -1.0, -1.0])  # x right, y down the table's -y, z down
    cam_to_table[:3, 3] = [0.0, 0.0, 0.5]
    box_to_table = np.eye(4)
    box_to_table[2, 3] = BOX[2] / 2
    return np.linalg.inv(cam_to_table), box_to_table


def _top_down(angle_deg: float = 0.0) -> np.ndarray:
    """Gripper rotation (table frame): approach -z, closing along +x turned by ``angle`` about z."""
    a = math.radians(angle_deg)
    closing = np.array([math.cos(a), math.sin(a), 0.0])
    approach = np.array([0.0, 0.0, -1.0])
    return np.stack([approach, closing, np.cross(approach, closing)], axis=1)


def _cases(rng: np.random.Generator, n_random: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Named single-grasp cases and a random group, as (N, 17) rows in the table frame."""
    top = np.array([0.0, 0.0, BOX[2]])
    named: list[tuple[str, float, float, np.ndarray, np.ndarray]] = [
        ("aligned w0.06 d0.03", 0.06, 0.03, top, _top_down())
    ]
    for angle in (0, 10, 20, 25, 30, 35, 40, 44, 46, 50, 52, 55):
        named.append((f"closing rotated {angle} deg", 0.08, 0.03, top, _top_down(angle)))
    for width in (0.035, 0.039, 0.041, 0.06, 0.10):
        named.append((f"width {width}", width, 0.03, top, _top_down()))
    for depth in (0.0, 0.005, 0.03, 0.06, 0.095, 0.105):
        named.append((f"depth {depth}", 0.06, depth, top, _top_down()))
    named.append(("1 cm above top, d0.03", 0.06, 0.03, top + [0, 0, 0.01], _top_down()))
    named.append(("2.5 cm above top, d0.02", 0.06, 0.02, top + [0, 0, 0.025], _top_down()))
    side = np.stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], axis=1)  # approach +y
    named.append(("side grasp d0.02", 0.06, 0.02, np.array([0.0, -BOX[1] / 2, 0.05]), side))
    named.append(("free space", 0.06, 0.03, np.array([0.2, 0.0, 0.1]), _top_down()))

    def row(score: float, width: float, depth: float, t: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.concatenate([[score, width, 0.02, depth], r.reshape(-1), t, [-1]])

    names = [n[0] for n in named]
    single = [row(1.0, w, d, t, r) for _, w, d, t, r in named]
    group = []
    for k in range(n_random):
        if k % 2 == 0:  # random top-down on the top face
            r = _top_down(rng.uniform(0, 180))
            t = top + [rng.uniform(-0.02, 0.02), rng.uniform(-0.03, 0.03), rng.uniform(-0.005, 0.01)]
        else:  # random 6-DoF near the box surface
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            x, y, z, w = q
            r = np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                ]
            )
            t = np.array([0.0, 0.0, 0.05]) + rng.uniform(-0.05, 0.05, 3) * [1, 1, 1.2]
            t[2] = max(t[2], 0.005)
        rec = row(rng.uniform(), rng.uniform(0.03, 0.10), rng.choice([0.01, 0.02, 0.03, 0.04]), t, r)
        group.append(rec)
        names.append(f"random {k}")
        single.append(rec)
    return names, np.array(single), np.array(group)


def _to_camera(rows: np.ndarray, table_to_cam: np.ndarray) -> np.ndarray:
    out = rows.copy()
    r = rows[:, 4:13].reshape(-1, 3, 3)
    out[:, 4:13] = (table_to_cam[:3, :3][None] @ r).reshape(-1, 9)
    out[:, 13:16] = rows[:, 13:16] @ table_to_cam[:3, :3].T + table_to_cam[:3, 3]
    return out


def _ours(case: dict[str, np.ndarray], dense: np.ndarray, normals: np.ndarray) -> dict[str, object]:
    from e3grasp_client.grasps import Grasps

    from training.eval.view_eval import EvalConfig, SceneObject, evaluate_view

    pose = case["pose"]
    obj = SceneObject(
        0,
        dense @ pose[:3, :3].T + pose[:3, 3],
        normals @ pose[:3, :3].T,
        case["model_voxels"] @ pose[:3, :3].T + pose[:3, 3],
    )
    config = EvalConfig(nms_flip_aware=False)  # as graspnetAPI's grasp_nms
    qualities, failed = [], []
    for row in case["single"]:
        result = evaluate_view(Grasps.from_graspnet_array(row[None]), [obj], case["table"], config)
        qualities.append(float(result.qualities[0]))
        failed.append(bool(result.colliding[0] or result.empty[0]))
    group = evaluate_view(Grasps.from_graspnet_array(case["group"]), [obj], case["table"], config)
    return {
        "qualities": qualities,
        "failed_checks": failed,
        "group_evaluated": group.counts["evaluated"],
        "group_ap_per_mu": group.precision.mean(axis=0).tolist(),
    }


def _emit(report: dict[str, object]) -> None:
    sys.stdout.write(json.dumps(report) + "\n")


def _analytic(rows: np.ndarray, pose: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """Exact box answer: the jaw line's entry / exit faces by slab intersection (−1 if checks failed)."""
    half = np.asarray(BOX) / 2
    inv = np.linalg.inv(pose)
    out = np.full(len(rows), -1.0)
    for i, row in enumerate(rows):
        if failed[i]:
            continue
        r, t, w, d = row[4:13].reshape(3, 3), row[13:16], min(max(row[1], 0.0), 0.1), row[3]
        c = inv[:3, :3] @ (t + d * r[:, 0]) + inv[:3, 3]
        b = inv[:3, :3] @ r[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - c) / b, (half - c) / b
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        lo = np.where(np.abs(b) < 1e-12, np.where(np.abs(c) <= half, -np.inf, np.inf), lo)
        hi = np.where(np.abs(b) < 1e-12, np.where(np.abs(c) <= half, np.inf, -np.inf), hi)
        s_in, s_out = lo.max(), hi.min()
        # Each jaw marches from ±w/2 to the centre: entry in [−w/2, 0], exit in [0, w/2].
        if not (s_in <= s_out and -w / 2 <= s_in <= 0.0 <= s_out <= w / 2):
            continue
        worst = min(abs(b[int(np.argmax(lo))]), abs(b[int(np.argmin(hi))]))
        needed = math.tan(math.acos(min(worst, 1.0)))
        passing = [mu for mu in MU_GRID if needed <= mu + 1e-9]
        out[i] = passing[0] if passing else -1.0
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--oracle-python", help="python of an environment with graspnetAPI installed")
    parser.add_argument("--workdir", help="keep the generated files here (default: a temporary directory)")
    parser.add_argument("--random", type=int, default=100, help="random grasps (also scored as one view)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--oracle-side", metavar="DIR", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.oracle_side:
        _oracle(Path(args.oracle_side))
        return 0
    if not args.oracle_python:
        _emit({"available": False, "reason": "pass --oracle-python (graspnetAPI environment)"})
        return 2

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from model.gripper import voxel_downsample
    from training.eval.primitives import box_surface, table_block

    rng = np.random.default_rng(args.seed)
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="crosscheck_"))
    workdir.mkdir(parents=True, exist_ok=True)
    _write_dexnet_box(workdir, rng)
    table_to_cam, box_to_table = _frames()
    dense, normals = box_surface(BOX, spacing=0.001)
    names, single, group = _cases(rng, args.random)
    case = {
        "model_voxels": voxel_downsample(dense, MODEL_VOXEL),
        "pose": table_to_cam @ box_to_table,
        "table": table_block() @ table_to_cam[:3, :3].T + table_to_cam[:3, 3],
        "single": _to_camera(single, table_to_cam),
        "group": _to_camera(group, table_to_cam),
    }
    np.savez(workdir / "case.npz", **case)
    done = subprocess.run([args.oracle_python, __file__, "--oracle-side", str(workdir)], check=False)
    if done.returncode != 0:
        _emit({"available": False, "reason": f"oracle exited with {done.returncode}"})
        return 1
    theirs = json.loads((workdir / "oracle.json").read_text())
    ours = _ours(case, dense, normals)

    q_ours, q_theirs = np.array(ours["qualities"]), np.array(theirs["qualities"])
    f_ours, f_theirs = np.array(ours["failed_checks"]), np.array(theirs["failed_checks"])
    n_named = len(names) - args.random
    q_exact = _analytic(case["single"], case["pose"], f_ours)
    disagreements = [
        {"case": names[i], "ours": q_ours[i], "graspnetAPI": q_theirs[i], "exact": q_exact[i],
         "ours_failed_checks": bool(f_ours[i]),
         "graspnetAPI_failed_checks": bool(f_theirs[i])}
        for i in np.flatnonzero(q_ours != q_theirs)
    ]  # fmt: skip
    _emit(
        {
            "available": True,
            "cases": len(names),
            "named_cases": n_named,
            "quality_agreement": round(float(np.mean(q_ours == q_theirs)), 4),
            "quality_agreement_named": round(float(np.mean(q_ours[:n_named] == q_theirs[:n_named])), 4),
            "success_agreement_mu_0.8": round(
                float(np.mean(((q_ours > 0) & (q_ours <= 0.8)) == ((q_theirs > 0) & (q_theirs <= 0.8)))), 4
            ),
            "collision_or_empty_agreement": round(float(np.mean(f_ours == f_theirs)), 4),
            "exact_box_agreement": {
                "ours": round(float(np.mean(q_ours == q_exact)), 4),
                "graspnetAPI": round(float(np.mean(q_theirs == q_exact)), 4),
            },
            "group": {
                "evaluated": {"ours": ours["group_evaluated"], "graspnetAPI": theirs["group_evaluated"]},
                "AP_ours": round(100 * float(np.mean(ours["group_ap_per_mu"])), 3),
                "AP_graspnetAPI": round(100 * float(np.mean(theirs["group_ap_per_mu"])), 3),
            },
            "disagreements": disagreements,
            "workdir": str(workdir),
        }
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
