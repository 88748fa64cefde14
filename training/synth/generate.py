"""One synthetic scene end to end, and a resumable, multi-process run over many scenes.

A scene (``generate_scene``): draw 5–10 objects of the split's pool, settle them in a pen, render V views
on a hemisphere cap, add depth noise, label every object once (cached in ``grasp_label/``), compute the
scene's collision labels, and write the GraspNet layout atomically. Everything random comes from
``numpy.random.default_rng([seed, scene_id])`` and per-object labels from the object id, so a scene's
content does not depend on which worker made it or in which order.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
import traceback
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from training.labels.antipodal import LabelFileError, ObjectGrasps, antipodal_grasps, surface_cloud
from training.labels.collision import scene_collision_labels
from training.synth.camera import intrinsic_matrix, realsense_intrinsics, sample_camera_poses, sample_cell_cameras
from training.synth.environment import CellMix, RobotParts, build_cell, random_colour, table_layout
from training.synth.layout import FACTOR_DEPTH, SceneRecord, scene_name, write_model, write_scene
from training.synth.noise import add_depth_noise
from training.synth.objects import OBJECT_LIST, ObjectLibrary
from training.synth.scene import TabletopScene, collision_hull_path
from training.synth.sensors import SENSORS, apply_sensor, sensor_by_name
from training.synth.textures import random_light, texture_view

log = logging.getLogger("e3grasp.synth")

# 1: tabletop clutter on an endless plane, one camera; 2: robot cells (training/synth/environment.py),
# sensor families (sensors.py), procedural textures and lighting (textures.py).
GENERATOR_VERSION = 2
# Scene ids per split, so that runs of different splits never collide (GraspNet: 0–99 train,
# 100–189 test); our test scenes sit far above any train run.
SPLIT_FIRST_SCENE = {"train": 0, "seen": 5000, "novel": 6000}
SPLIT_MAX_SCENES = {"train": 5000, "seen": 1000, "novel": 1000}
SPLIT_OBJECT_POOL = {"train": "seen", "seen": "seen", "novel": "novel"}


@dataclass
class SynthConfig:
    """Settings of a run (all of them are recorded in each scene's ``e3grasp_scene.json``)."""

    out: str
    split: str = "train"
    views: int = 16
    width: int = 640
    height: int = 360
    seed: int = 0
    noise: bool = True
    objects_per_scene: tuple[int, int] = (5, 10)
    object_list: str = str(OBJECT_LIST)
    camera: str = "realsense"
    label_points: int = 500
    world: str = "cell"  # "cell" (generator v2) or "tabletop" (the v1 world: endless plane, one camera)
    mix: str = ""  # CellMix overrides, e.g. "bin=0.5,robot=0" (see environment.CellMix)
    sensors: str = "all"  # comma-separated sensor profile names, or "all"
    textures: bool = True

    def __post_init__(self) -> None:
        if self.split not in SPLIT_FIRST_SCENE:
            raise ValueError(f"split must be one of {sorted(SPLIT_FIRST_SCENE)}, got {self.split!r}")
        if self.views < 1:
            raise ValueError(f"views must be >= 1, got {self.views}")
        if self.width < 8 or self.height < 8:
            raise ValueError(f"size must be at least 8x8, got {self.width}x{self.height}")
        lo, hi = self.objects_per_scene
        if not 1 <= lo <= hi:
            raise ValueError(f"objects_per_scene must satisfy 1 <= min <= max, got {self.objects_per_scene}")
        if self.world not in ("cell", "tabletop"):
            raise ValueError(f"world must be 'cell' or 'tabletop', got {self.world!r}")
        CellMix.parse(self.mix)  # raises ValueError naming the bad part
        self.sensor_profiles()

    def cell_mix(self) -> CellMix:
        """The scene-part probabilities of this run."""
        return CellMix.parse(self.mix)

    def sensor_profiles(self) -> list:
        """The sensor profiles scenes draw from."""
        if self.sensors == "all":
            return list(SENSORS)
        return [sensor_by_name(name.strip()) for name in self.sensors.split(",") if name.strip()]


@dataclass
class RunSummary:
    """Outcome of :func:`run`."""

    done: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    failed: dict[int, str] = field(default_factory=dict)
    seconds: float = 0.0


def split_scene_ids(split: str, count: int) -> list[int]:
    """The ``count`` scene ids of a split (``train`` from 0, ``seen`` from 5000, ``novel`` from 6000)."""
    if count > SPLIT_MAX_SCENES[split]:
        raise ValueError(f"at most {SPLIT_MAX_SCENES[split]} scenes for split {split!r}, asked for {count}")
    first = SPLIT_FIRST_SCENE[split]
    return list(range(first, first + count))


class SceneGenerator:
    """Makes scenes for one config; holds the per-process caches (meshes, labels, clouds)."""

    def __init__(self, config: SynthConfig) -> None:
        self.config = config
        self.root = Path(config.out)
        self.library = ObjectLibrary(self.root / "cache", config.object_list)
        pool = SPLIT_OBJECT_POOL[config.split]
        self.pool = self.library.ids(pool)
        if not self.pool:
            raise ValueError(f"object list {config.object_list} has no {pool!r} objects")
        self._labels: dict[int, ObjectGrasps] = {}
        self._clouds: dict[int, np.ndarray] = {}

    def labels(self, object_id: int) -> ObjectGrasps:
        """The object's antipodal labels: from memory, ``grasp_label/NNN_labels.npz``, or computed now."""
        if object_id not in self._labels:
            path = self.root / "grasp_label" / f"{object_id:03d}_labels.npz"
            try:
                labels = ObjectGrasps.load(path)
            except LabelFileError:
                if path.exists():
                    log.warning("relabelling object %d: unreadable %s", object_id, path)
                labels = antipodal_grasps(self.library.mesh(object_id), self.config.label_points, seed=object_id)
                labels.save(path)
            self._labels[object_id] = labels
        return self._labels[object_id]

    def cloud(self, object_id: int) -> np.ndarray:
        """The object's surface cloud (object frame) for scene collision checks."""
        if object_id not in self._clouds:
            self._clouds[object_id] = surface_cloud(self.library.mesh(object_id), seed=object_id)
        return self._clouds[object_id]

    def prepare_object(self, object_id: int) -> None:
        """Build an object's one-off assets: mesh, collision hull, model file, grasp labels."""
        write_model(self.root, object_id, self.library.mesh(object_id))
        collision_hull_path(self.library, object_id)
        self.labels(object_id)
        self._labels.pop(object_id, None)  # keep the preparing process small

    def missing_objects(self) -> list[int]:
        """Objects of the pool whose one-off assets are not all on disk yet."""
        missing = []
        for object_id in self.pool:
            files = (
                self.root / "grasp_label" / f"{object_id:03d}_labels.npz",
                self.library.cache_dir / "hulls" / f"{object_id:03d}.obj",
                self.root / "models" / f"{object_id:03d}" / "nontextured.ply",
            )
            if not all(f.is_file() for f in files):
                missing.append(object_id)
        return missing

    def is_done(self, scene_id: int) -> bool:
        """Whether the scene is complete on disk (resume skips it)."""
        return (self.root / "scenes" / scene_name(scene_id)).is_dir()

    def generate(self, scene_id: int) -> dict:
        """Make and write one scene; returns timings (s) per stage."""
        if self.config.world == "tabletop":
            return self._write(scene_id, *self._tabletop(scene_id))
        return self._write(scene_id, *self._cell(scene_id))

    def _tabletop(self, scene_id: int) -> tuple:
        """Generator v1: clutter on an endless plane, GraspNet's RealSense, placeholder noise."""
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, scene_id])
        times: dict[str, float] = {}
        t = time.perf_counter()
        count = int(rng.integers(cfg.objects_per_scene[0], cfg.objects_per_scene[1] + 1))
        object_ids = [int(i) for i in rng.choice(self.pool, size=min(count, len(self.pool)), replace=False)]
        colours = rng.uniform(0.05, 0.95, size=(len(object_ids), 3))
        table_rgb = tuple(rng.uniform(0.3, 0.8, 3))
        for object_id in object_ids:
            write_model(self.root, object_id, self.library.mesh(object_id))
        with TabletopScene(self.library, table_rgb=table_rgb) as scene:
            scene.drop_objects(object_ids, rng, colours)
            poses = scene.object_poses()
            times["settle"] = time.perf_counter() - t
            intr = realsense_intrinsics(cfg.width, cfg.height)
            target = np.array([*np.median(poses[:, :2, 3], axis=0), 0.03])
            cameras = sample_camera_poses(rng, cfg.views, target)
            t = time.perf_counter()
            rgb, depth, label = [], [], []
            for cam in cameras:
                light = rng.normal(size=3) * [1, 1, 0.3] + [0, 0, 2]
                view = scene.render(cam, intr, cfg.width, cfg.height, light_dir=light)
                depth_m = add_depth_noise(view.depth_m, rng) if cfg.noise else view.depth_m
                rgb.append(view.rgb)
                depth.append(np.clip(np.round(depth_m * FACTOR_DEPTH), 0, 65535).astype(np.uint16))
                label.append(view.segmentation)
            times["render"] = time.perf_counter() - t
            extra = {"world": "tabletop", "width": cfg.width, "height": cfg.height}
            return object_ids, poses, cameras, intr, rgb, depth, label, [], extra, times

    def _cell(self, scene_id: int) -> tuple:
        """Generator v2: a robot cell (table edges, bins, walls, shelves, distractors, robot parts),
        a sensor drawn per scene with its family's depth artefacts, textures and lighting."""
        cfg = self.config
        mix = cfg.cell_mix()
        rng = np.random.default_rng([cfg.seed, scene_id])
        times: dict[str, float] = {}
        t = time.perf_counter()
        if rng.random() < mix.single_object:
            count = 1
        else:
            count = int(rng.integers(cfg.objects_per_scene[0], cfg.objects_per_scene[1] + 1))
        object_ids = [int(i) for i in rng.choice(self.pool, size=min(count, len(self.pool)), replace=False)]
        colours = np.array([random_colour(rng) for _ in object_ids])
        for object_id in object_ids:
            write_model(self.root, object_id, self.library.mesh(object_id))
        profiles = cfg.sensor_profiles()
        sensor = profiles[int(rng.integers(len(profiles)))]
        intr, height = sensor.intrinsics(cfg.width, rng)
        with TabletopScene(self.library, **table_layout(mix, rng)) as scene:
            distractors = [i for i in self.pool if i not in object_ids]
            cell = build_cell(scene, mix, rng, distractors)
            spread = 0.02 if count == 1 else 0.1
            scene.drop_objects(object_ids, rng, colours, spread=spread)
            poses = scene.object_poses()
            times["settle"] = time.perf_counter() - t
            target = np.array([*np.median(poses[:, :2, 3], axis=0), 0.03])
            cameras = sample_cell_cameras(rng, cfg.views, target, facing_azimuth=cell.wall_azimuth)
            robot = RobotParts(scene, rng) if rng.random() < mix.robot else None
            cell.robot = robot is not None
            t = time.perf_counter()
            rgb, depth, label = [], [], []
            for cam in cameras:
                if robot is not None:
                    robot.place(cam, target, rng, visible=rng.random() < 0.75)
                light = rng.normal(size=3) * [1, 1, 0.3] + [0, 0, 2]
                view = scene.render(cam, intr, cfg.width, height, light_dir=light, light=random_light(rng))
                image = view.rgb
                if cfg.textures and view.body_ids is not None:
                    image = texture_view(image, view.body_ids, scene.colours, rng)
                depth_m = apply_sensor(view.depth_m, intr, sensor, rng) if cfg.noise else view.depth_m
                rgb.append(image)
                depth.append(np.clip(np.round(depth_m * FACTOR_DEPTH), 0, 65535).astype(np.uint16))
                label.append(view.segmentation)
            times["render"] = time.perf_counter() - t
            obstacles = list(scene.env_clouds)
        extra = {
            "world": "cell",
            "width": cfg.width,
            "height": height,
            "sensor": sensor.name,
            "sensor_family": sensor.family,
            "cell": {"parts": cell.parts, "robot": cell.robot, "inner_half": cell.inner_half},
        }
        return object_ids, poses, cameras, intr, rgb, depth, label, obstacles, extra, times

    def _write(
        self,
        scene_id: int,
        object_ids: list[int],
        poses: np.ndarray,
        cameras: np.ndarray,
        intr,
        rgb: list[np.ndarray],
        depth: list[np.ndarray],
        label: list[np.ndarray],
        obstacles: list[np.ndarray],
        extra: dict,
        times: dict[str, float],
    ) -> dict:
        cfg = self.config
        t = time.perf_counter()
        labels = [self.labels(i) for i in object_ids]
        times["object_labels"] = time.perf_counter() - t
        t = time.perf_counter()
        collision = scene_collision_labels(labels, poses, [self.cloud(i) for i in object_ids], obstacles=obstacles)
        times["collision"] = time.perf_counter() - t
        t = time.perf_counter()
        info = {
            "generator_version": GENERATOR_VERSION,
            "scene_id": scene_id,
            "config": {k: v for k, v in asdict(cfg).items() if k != "out"},
            "split": cfg.split,
            "depth_scale": 1.0 / FACTOR_DEPTH,
            "table_z": 0.0,
            **extra,
        }
        record = SceneRecord(
            scene_id=scene_id,
            object_ids=object_ids,
            object_poses=poses,
            camera_poses=cameras,
            intrinsic_matrix=intrinsic_matrix(intr),
            rgb=rgb,
            depth=depth,
            label=label,
            collision=collision,
            info=info,
        )
        write_scene(self.root, record, cfg.camera)
        times["write"] = time.perf_counter() - t
        return times


_WORKER: SceneGenerator | None = None


def _init_worker(config: SynthConfig) -> None:
    global _WORKER
    _WORKER = SceneGenerator(config)


def _work(scene_id: int) -> tuple[int, str | None, dict]:
    assert _WORKER is not None
    try:
        return scene_id, None, _WORKER.generate(scene_id)
    except Exception as exc:  # one bad scene must not kill a long run
        return scene_id, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}", {}


def _prepare(object_id: int) -> tuple[int, str | None]:
    assert _WORKER is not None
    try:
        _WORKER.prepare_object(object_id)
        return object_id, None
    except Exception as exc:  # a broken object fails the scenes that draw it, not the run
        return object_id, f"{type(exc).__name__}: {exc}"


def run(config: SynthConfig, scene_ids: Iterable[int], workers: int = 1, progress: bool = True) -> RunSummary:
    """Generate every scene of ``scene_ids`` that is not on disk yet; failures are logged and counted.

    First the one-off per-object assets of the split's object pool are built in parallel (each object
    by one worker), then the scenes.
    """
    start = time.perf_counter()
    summary = RunSummary()
    gen = SceneGenerator(config)
    todo = []
    for scene_id in scene_ids:
        (summary.skipped if gen.is_done(scene_id) else todo).append(scene_id)
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="scene", desc=f"synth {config.split}", smoothing=0.1)

    def record(scene_id: int, error: str | None, times: dict) -> None:
        if error is None:
            summary.done.append(scene_id)
            log.info("%s done %s", scene_name(scene_id), {k: round(v, 2) for k, v in times.items()})
        else:
            summary.failed[scene_id] = error.splitlines()[0]
            log.error("%s failed (skipped): %s", scene_name(scene_id), error)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(failed=len(summary.failed))

    objects = gen.missing_objects() if todo else []
    if objects:
        log.info("preparing %d objects (mesh, collision hull, grasp labels), once", len(objects))
    if workers <= 1 or len(todo) <= 1:
        global _WORKER
        _WORKER = gen
        _run_objects(map(_prepare, objects), len(objects), progress)
        for scene_id in todo:
            record(*_work(scene_id))
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(config,)) as pool:
            _run_objects(pool.imap_unordered(_prepare, objects, chunksize=1), len(objects), progress)
            for result in pool.imap_unordered(_work, todo, chunksize=1):
                record(*result)
    if bar is not None:
        bar.close()
    summary.seconds = time.perf_counter() - start
    return summary


def _run_objects(results: Iterable[tuple[int, str | None]], total: int, progress: bool) -> None:
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="object", desc="objects")
    for object_id, error in results:
        if error is not None:
            log.error("object %d could not be prepared: %s", object_id, error)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
