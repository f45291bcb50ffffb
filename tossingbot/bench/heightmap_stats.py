"""Record heightmap normalisation statistics in the simulator (Sec. III-A: "a pre-recorded dataset of 100 images").

Each image: the bin is emptied, 12 objects drawn from ``objects`` are dropped into it (``SimCell.drop_objects``,
the paper's training reset), and the side camera's RGB-D frame becomes a heightmap
(``tossingbot.perception.heightmap``).

    tossingbot record-heightmap-stats --json configs/heightmap_stats_sim.json   # 100 images, seed 0

writes the default file shipped with the repository.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

from tossingbot.cell.config import CONFIG_DIR, DEFAULT_CELL, load_cell
from tossingbot.perception.heightmap import (
    Heightmap,
    HeightmapSpec,
    HeightmapStats,
    heightmap_from_rgbd,
    record_heightmap_stats,
)

DEFAULT_STATS = CONFIG_DIR / "heightmap_stats_sim.json"
OBJECTS_PER_IMAGE = 12  # the paper's n in simulation


def sim_heightmaps(cell_path: str | Path | None = None, n: int = 100, seed: int = 0, objects=("seen",),
                   n_objects: int = OBJECTS_PER_IMAGE, noise: bool = False,
                   camera: str = "side") -> Iterator[Heightmap]:
    """``n`` heightmaps of freshly dropped bins (one simulated cell, re-dropped for every image)."""
    from tossingbot.cell.sim_spec import build_sim_cell

    if n < 1 or n_objects < 0:
        raise ValueError(f"n ({n}) must be >= 1 and n_objects ({n_objects}) >= 0")
    cell = load_cell(cell_path or DEFAULT_CELL)
    spec = HeightmapSpec.from_workspace(cell.workspace)
    with build_sim_cell(cell_path, seed=seed, noise=noise) as sim:
        if camera not in sim.cameras:
            raise ValueError(f"camera {camera!r} is not in the cell (cameras: {sorted(sim.cameras)})")
        cam = sim.cameras[camera]
        for _ in range(n):
            sim.clear_objects()
            if n_objects:
                sim.drop_objects(list(objects), n_objects)
            frame = cam.read()
            yield heightmap_from_rgbd(frame.color, frame.depth, cam.intrinsics, cam.extrinsics, spec)


def record_sim_heightmap_stats(cell_path: str | Path | None = None, n: int = 100, seed: int = 0, objects=("seen",),
                               n_objects: int = OBJECTS_PER_IMAGE, noise: bool = False,
                               progress: Callable[[int, int], None] | None = None) -> HeightmapStats:
    """Mean/std of ``n`` simulated side-camera heightmaps of bins with ``n_objects`` dropped objects."""
    def counted() -> Iterator[Heightmap]:
        for k, hm in enumerate(sim_heightmaps(cell_path, n, seed, objects, n_objects, noise), start=1):
            if progress is not None:
                progress(k, n)
            yield hm

    cell = Path(cell_path or DEFAULT_CELL)
    source = (f"simulator: cell {cell.name}, {n} images, {n_objects} objects from {list(objects)} each, "
              f"side camera, seed {seed}, noise {'on' if noise else 'off'}")
    return record_heightmap_stats(counted(), source=source)
