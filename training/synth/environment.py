"""The robot cell around the objects: finite tables, bins and trays, walls, shelves, boxes, distractors,
and robot parts entering the view.

Real cells put bins, rims, fingers and shelves in view, and a detector trained on an endless plane
fires on them (issue 12). Every piece here is environment: label 0 in the segmentation, no grasp labels,
so 0 in the location heatmap, but its surface points join the scene's collision labels, so a labelled
grasp never passes through a bin wall. Each scene draws its cell from a :class:`CellMix` of
probabilities (``e3grasp synth --mix``).

World frame: the table top is z = 0 and the objects are dropped around the origin (within ±0.18 m).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

from training.synth.scene import TabletopScene

# Bin and tray inner walls stand outside the 36 × 36 cm drop pen, so objects always fall inside.
MIN_INNER_HALF = 0.19


@dataclass(frozen=True)
class CellMix:
    """Per-scene probabilities of each part of the cell (each drawn independently).

    Attributes:
        finite_table: a table of limited size with a floor below (else an endless plane).
        bin: a bin or tote with 5–22 cm walls around the objects.
        tray: a tray with 2–5 cm walls (only when there is no bin).
        back_wall: a wall behind the workspace (cameras then look towards it).
        shelf: shelf boards on the back wall, carrying distractors.
        boxes: 1–3 boxes beside the workspace, carrying distractors.
        robot: robot fingers and an arm link entering from an image border (per view).
        single_object: one object only (the rest of the count goes to distractors).
    """

    finite_table: float = 0.6
    bin: float = 0.3
    tray: float = 0.15
    back_wall: float = 0.35
    shelf: float = 0.5
    boxes: float = 0.4
    robot: float = 0.35
    single_object: float = 0.25

    @classmethod
    def parse(cls, text: str) -> CellMix:
        """``"bin=0.5,robot=0"`` → a mix with those fields changed; ``"none"`` → all zero (the old world)."""
        if text.strip() == "none":
            return cls(**{f.name: 0.0 for f in fields(cls)})
        values = asdict(cls())
        for item in filter(None, (s.strip() for s in text.split(","))):
            name, _, value = item.partition("=")
            if name not in values:
                raise ValueError(f"--mix: unknown part {name!r}; known: {sorted(values)}")
            try:
                p = float(value)
            except ValueError:
                raise ValueError(f"--mix: {item!r} is not PART=probability") from None
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"--mix: {name} must be in [0, 1], got {p}")
            values[name] = p
        return cls(**values)


@dataclass
class Cell:
    """What one scene's cell holds (recorded in ``e3grasp_scene.json``)."""

    parts: list[str] = field(default_factory=list)
    wall_azimuth: float | None = None  # direction (rad) from the workspace to the back wall
    inner_half: tuple[float, float] | None = None  # bin/tray inner half-size (m)
    robot: bool = False


def random_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """A colour from saturated to grey, dark to bright (real cells have both)."""
    if rng.random() < 0.35:
        g = rng.uniform(0.1, 0.95)
        return (float(g), float(g * rng.uniform(0.9, 1.1)), float(g * rng.uniform(0.9, 1.1)))
    return tuple(float(c) for c in rng.uniform(0.05, 0.95, 3))  # type: ignore[return-value]


def table_layout(mix: CellMix, rng: np.random.Generator) -> dict:
    """Keyword arguments of :class:`TabletopScene` for this scene's table and floor."""
    if rng.random() < mix.finite_table:
        half = (float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.6)))
        # Off-centre, so that one edge is often near the objects and in view.
        center = tuple(float(rng.uniform(-(h - 0.25), h - 0.25)) for h in half)
        return {
            "table_rgb": random_colour(rng),
            "table_half": half,
            "table_center": center,
            "floor_rgb": random_colour(rng),
            "floor_z": float(rng.uniform(-0.9, -0.6)),
        }
    return {"table_rgb": random_colour(rng), "table_half": (2.5, 2.5)}


def build_cell(scene: TabletopScene, mix: CellMix, rng: np.random.Generator, distractor_pool: list[int]) -> Cell:
    """Add the scene's bin/tray, walls, shelves, boxes and distractors; call before dropping objects."""
    cell = Cell()
    if rng.random() < mix.bin:
        _add_container(scene, rng, height=(0.05, 0.22), cell=cell, name="bin")
    elif rng.random() < mix.tray:
        _add_container(scene, rng, height=(0.02, 0.05), cell=cell, name="tray")
    if rng.random() < mix.back_wall:
        cell.wall_azimuth = float(rng.uniform(0, 2 * np.pi))
        distance = float(rng.uniform(0.3, 0.6))
        _add_back_wall(scene, rng, cell.wall_azimuth, distance, mix, distractor_pool, cell)
    if rng.random() < mix.boxes:
        for _ in range(int(rng.integers(1, 4))):
            _add_side_box(scene, rng, distractor_pool, cell)
    return cell


def _add_container(
    scene: TabletopScene, rng: np.random.Generator, height: tuple[float, float], cell: Cell, name: str
) -> None:
    hx, hy = (float(rng.uniform(MIN_INNER_HALF, 0.3)) for _ in range(2))
    h = float(rng.uniform(*height))
    t = float(rng.uniform(0.006, 0.02))
    colour = random_colour(rng)
    for axis in range(2):
        for sign in (-1.0, 1.0):
            half = [t / 2, hy + t, h / 2] if axis == 0 else [hx + t, t / 2, h / 2]
            pos = [0.0, 0.0, h / 2]
            pos[axis] = sign * ((hx, hy)[axis] + t / 2)
            scene.add_box(half, pos, colour)
            if name == "bin" and rng.random() < 0.5:  # an outward rim lip, as totes have
                lip = float(rng.uniform(0.01, 0.03))
                rim_half = [lip / 2, hy + t + lip, 0.004] if axis == 0 else [hx + t + lip, lip / 2, 0.004]
                rim_pos = [0.0, 0.0, h - 0.004]
                rim_pos[axis] = sign * ((hx, hy)[axis] + t + lip / 2)
                scene.add_box(rim_half, rim_pos, colour)
    if rng.random() < 0.5:  # a floor plate of another colour (1 mm: objects rest on the table as before)
        scene.add_box([hx, hy, 0.0005], [0.0, 0.0, -0.0004], random_colour(rng), cloud=False, collide=False)
    cell.parts.append(name)
    cell.inner_half = (hx, hy)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _add_back_wall(
    scene: TabletopScene,
    rng: np.random.Generator,
    azimuth: float,
    distance: float,
    mix: CellMix,
    pool: list[int],
    cell: Cell,
) -> None:
    rot = _rotation_z(azimuth)  # local x points from the workspace to the wall
    height = float(rng.uniform(0.4, 1.0))
    half_width = float(rng.uniform(0.4, 1.0))
    centre = rot @ np.array([distance + 0.01, 0.0, height / 2 - 0.1])
    scene.add_box([0.01, half_width, height / 2], centre.tolist(), random_colour(rng), rotation=rot)
    cell.parts.append("back_wall")
    if rng.random() < mix.shelf:
        colour = random_colour(rng)
        for _ in range(int(rng.integers(1, 3))):
            z = float(rng.uniform(0.12, 0.5))
            depth = float(rng.uniform(0.1, 0.2))
            board = rot @ np.array([distance - depth / 2, 0.0, z])
            scene.add_box([depth / 2, half_width, 0.008], board.tolist(), colour, rotation=rot)
            for _ in range(int(rng.integers(0, 4))):
                local = np.array([distance - depth / 2, rng.uniform(-half_width, half_width) * 0.8, z + 0.008])
                _add_distractor(scene, rng, pool, rot @ local)
        cell.parts.append("shelf")


def _add_side_box(scene: TabletopScene, rng: np.random.Generator, pool: list[int], cell: Cell) -> None:
    azimuth = float(rng.uniform(0, 2 * np.pi))
    half = rng.uniform(0.04, 0.15, 3)
    radius = float(rng.uniform(0.3, 0.55)) + half[:2].max()
    rot = _rotation_z(float(rng.uniform(0, np.pi)))
    centre = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth), half[2]])
    scene.add_box(half.tolist(), centre.tolist(), random_colour(rng), rotation=rot)
    if rng.random() < 0.6:
        _add_distractor(scene, rng, pool, centre + [0.0, 0.0, half[2]])
    cell.parts.append("box")


def _add_distractor(scene: TabletopScene, rng: np.random.Generator, pool: list[int], base: np.ndarray) -> None:
    """An unlabelled object standing on ``base`` (its lowest point touches it)."""
    if not pool:
        return
    object_id = int(rng.choice(pool))
    mesh = scene.library.mesh(object_id)
    pose = np.eye(4)
    pose[:3, :3] = _rotation_z(float(rng.uniform(0, 2 * np.pi)))
    low = float((mesh.vertices @ pose[:3, :3].T)[:, 2].min())
    pose[:3, 3] = base + [0.0, 0.0, -low + 0.001]
    scene.add_static_object(object_id, pose, random_colour(rng))


class RobotParts:
    """Two fingers and an arm link, placed per view so that they enter the image from a border.

    They sit between the camera and the workspace (35–75 % of the way), so they occlude and appear in
    depth like a robot's own gripper in a real cell, but never touch the labelled objects.
    """

    def __init__(self, scene: TabletopScene, rng: np.random.Generator) -> None:
        self.scene = scene
        colour = (
            random_colour(rng) if rng.random() < 0.4 else (float(rng.uniform(0.7, 0.95)),) * 3  # often white/grey
        )
        self.finger_half = np.array([rng.uniform(0.006, 0.012), rng.uniform(0.008, 0.015), rng.uniform(0.03, 0.06)])
        self.link_half = np.array([rng.uniform(0.03, 0.06), rng.uniform(0.02, 0.04), rng.uniform(0.03, 0.05)])
        self.opening = float(rng.uniform(0.03, 0.09))
        self.bodies = [
            scene.add_box(self.finger_half.tolist(), [0, 0, -10.0], colour, cloud=False, collide=False),
            scene.add_box(self.finger_half.tolist(), [0, 0, -10.5], colour, cloud=False, collide=False),
            scene.add_box(self.link_half.tolist(), [0, 0, -11.0], random_colour(rng), cloud=False, collide=False),
        ]

    def place(self, camera_pose: np.ndarray, target: np.ndarray, rng: np.random.Generator, visible: bool) -> None:
        """Put the parts in front of this view's camera at an image border (or far away if not visible)."""
        if not visible:
            for k, body in enumerate(self.bodies):
                far = np.eye(4)
                far[:3, 3] = [0.0, 0.0, -10.0 - k]
                self.scene.move_body(body, far)
            return
        distance = float(np.linalg.norm(target - camera_pose[:3, 3])) * rng.uniform(0.35, 0.75)
        # Image border in camera coordinates: (x, y) ~ ±0.3–0.45 of the depth, the fingers pointing inwards.
        side = int(rng.integers(0, 4))
        along = float(rng.uniform(-0.25, 0.25))
        edge = float(rng.uniform(0.28, 0.42))
        x, y = [(along, edge), (along, -edge), (edge, along), (-edge, along)][side]
        inward = -np.array([x, y]) / np.hypot(x, y)
        centre_cam = np.array([x * distance, y * distance, distance])
        # Finger frame: local z along the finger, pointing into the image; local x across the opening.
        z_axis = np.array([inward[0], inward[1], rng.uniform(0.2, 1.0)])
        z_axis /= np.linalg.norm(z_axis)
        x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
        x_axis = x_axis / max(np.linalg.norm(x_axis), 1e-9)
        y_axis = np.cross(z_axis, x_axis)
        r_cam = np.stack([x_axis, y_axis, z_axis], axis=1)
        r_world = camera_pose[:3, :3] @ r_cam
        for k, sign in enumerate((-1.0, 1.0)):
            pos = centre_cam + r_cam @ [sign * self.opening / 2, 0.0, 0.0]
            self.scene.move_body(self.bodies[k], _pose(r_world, camera_pose[:3, :3] @ pos + camera_pose[:3, 3]))
        link = centre_cam - r_cam @ [0.0, 0.0, self.finger_half[2] + self.link_half[2]]
        self.scene.move_body(self.bodies[2], _pose(r_world, camera_pose[:3, :3] @ link + camera_pose[:3, 3]))


def _pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, translation
    return pose
