"""``e3grasp synth --check DIR``: validate a GraspNet-layout dataset and count what it holds."""

from __future__ import annotations

from pathlib import Path

from training.dataset import DatasetError, GraspNetLayout


def check_dataset(root: Path, camera: str = "realsense", views_per_scene: int | None = None) -> dict:
    """Open every scene: first and last view's images and meta, its collision labels and its objects' labels.

    Returns:
        A JSON-ready dict: counts per split, views, objects, grasps of the first view, temporary
        (unfinished) directories, and a list of errors (each naming the file).
    """
    report: dict = {"root": str(root), "scenes": 0, "views": 0, "splits": {}, "objects": 0, "errors": []}
    try:
        ds = GraspNetLayout(root, camera)
    except DatasetError as exc:
        report["errors"].append(str(exc))
        return report
    objects: set[int] = set()
    grasps = 0
    for scene_id in ds.scene_ids():
        try:
            info = ds.scene_info(scene_id) or {}
            split = info.get("split", "graspnet")
            views = ds.view_ids(scene_id)
            if not views:
                raise DatasetError(f"no views in {ds.camera_dir(scene_id) / 'rgb'}")
            if views_per_scene is not None and len(views) != views_per_scene:
                raise DatasetError(f"{ds.scene_dir(scene_id)}: {len(views)} views, expected {views_per_scene}")
            for ann in {views[0], views[-1]}:
                ds.load_view(scene_id, ann)
            grasps += len(ds.load_grasps(scene_id, views[0]))
            objects.update(ds.object_id_list(scene_id))
        except DatasetError as exc:
            report["errors"].append(str(exc))
            continue
        report["scenes"] += 1
        report["views"] += len(views)
        report["splits"][split] = report["splits"].get(split, 0) + 1
    report["objects"] = len(objects)
    report["grasps_first_views"] = grasps
    report["unfinished_tmp_dirs"] = sorted(p.name for p in (root / "scenes").glob(".tmp_*"))
    return report
