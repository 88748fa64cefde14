"""The cropped voxel grid of the batched collision check holds exactly the whole-cloud grid's voxels.

``model.gripper._cropped_centroids`` voxelises only the points of the columns a gripper box touches and
groups them column by column; every centroid it returns must be bitwise a centroid of
``voxel_downsample`` on the whole cloud, and it must return every voxel that has a point in a touched
column.
"""

from __future__ import annotations

import numpy as np
import pytest

from model import gripper as gr
from model import postprocess as pp
from tests.model.test_postprocess_vectorised import FRAMES, SERVICE_GRIPPER, _cloud, _prepared, _recorded, _top


def _rows(columns: np.ndarray) -> set[tuple[float, float, float]]:
    return {tuple(row) for row in np.asarray(columns).T.tolist()}


@pytest.mark.parametrize("name", FRAMES)
def test_cropped_centroids_are_the_whole_grids_voxels_of_touched_columns(name: str) -> None:
    cloud = _cloud(_prepared(name))
    grasps = _top(_recorded(name), pp.MIN_CANDIDATES)
    voxel = pp.COLLISION_VOXEL
    columns = np.ascontiguousarray(cloud.T)
    origin = columns.min(axis=1)
    spread = columns.max(axis=1) - origin
    a, b, c = (int(k) for k in np.argsort(-spread))
    axes = (a, c, b)
    slices = gr._column_slices(gr._gripper_boxes(grasps, SERVICE_GRIPPER), origin, gr._COLUMN_VOXELS * voxel, axes)
    got = gr._cropped_centroids(columns, voxel, origin, spread, axes, slices)
    assert got is not None

    # Expected: the whole cloud's voxels that hold a point of a touched column.
    cells = ((columns - origin[:, None]) / voxel).astype(np.int64)
    col_a, col_c, _, _, touched = slices
    shape = (int(cells[a].max()) // gr._COLUMN_VOXELS + 1, int(cells[b].max()) // gr._COLUMN_VOXELS + 1)
    marks = gr._touched_columns(col_a, col_c, touched, shape)
    kept = marks[cells[a] // gr._COLUMN_VOXELS, cells[b] // gr._COLUMN_VOXELS]
    whole = gr.voxel_downsample(cloud, voxel)
    whole_cells = ((cloud - origin) / voxel).astype(np.int64)
    keys = (whole_cells[:, 0] * (cells[1].max() + 1) + whole_cells[:, 1]) * (cells[2].max() + 1) + whole_cells[:, 2]
    wanted = np.unique(keys[kept])
    assert 0 < got.shape[1] == len(wanted) < len(whole)
    assert _rows(got) <= _rows(whole.T)
