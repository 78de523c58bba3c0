"""A fine grid that follows the person through the capture volume.

A fixed grid loses anyone who walks out of it, and widening it by hand costs in proportion to
its volume (the 3.2 m x 3.2 m walk of the README costs 2.7x the 2 m cube). Here the grid is the
**capture volume**: the cells from the floor to ``height`` whose centre at least
``min_cameras`` cameras see (:func:`capture_volume`), and per frame

1. the **box** (``box_size`` m across, floor to ``height``) is fused coarse to fine
   (:class:`~occ_fusion.multires.CoarseFineFusion`): 2 cm voxels around the person;
2. the box follows: once it holds at least ``min_voxels`` voxels above 0.5, it is recentred
   (whole coarse cells, when the centre of those voxels has moved ``follow_step`` m or more)
   on them for the next frame;
3. every ``search_period`` frames, and at once whenever the box holds fewer than
   ``min_voxels``, the **search** fuses the whole volume at ``search_factor`` times the coarse
   cell (8 cm by default; eq. 1 at the cell centres, the same early exit as the coarse pass),
   but for the layers below ``shadow_height``.
   A box without a person then jumps to the largest group of occupied search cells (connected
   in the floor plane) and the frame is fused again there: a person who enters anywhere is
   found in the frame in which the search sees them.

Cost: the box's is that of a fixed grid of its size coarse to fine, whatever the room's size.
The search visits every 8 cm cell of the volume once per search (about 0.5 ms per 100 000 cells
on one core, the first camera; each later camera only the cells still possible), and its pixel
terms are at most the cameras' images: it grows with the room only through the number of 8 cm
cells. Memory grows with the room: the coarse cells' pixel keys (4 bytes per 4 cm cell and
camera, 33 MB for the 5.5 m x 5.5 m x 2.2 m volume of the synthetic rig).

Both lattices share one :class:`~occ_fusion.multires.PixelTerms`, so a tile of pixel terms is
computed once per frame whoever reads it first.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from occ_fusion.fusion import FusionParams, shadow_layers
from occ_fusion.grid import GridSpec
from occ_fusion.multires import CoarseFineFusion, PixelTerms
from occ_fusion.project import RigArrays, project_lattice
from occ_msgs_py.camera import CameraModel
from occ_msgs_py.rig import convergence_point

#: Probability above which a voxel or a search cell counts as occupied (as publish_threshold).
OCCUPIED = 0.5


def cameras_seeing(cameras: list[CameraModel], grid: GridSpec) -> np.ndarray:
    """Number of cameras that see each voxel centre of ``grid``, shape ``grid.shape``, int."""
    rig = RigArrays(cameras)
    keys = np.empty((len(cameras), grid.num_voxels, 1), dtype=np.int32)
    project_lattice(*rig.args(), grid.min_xyz, grid.voxel_size,
                    np.arange(grid.num_voxels, dtype=np.int64), np.array(grid.shape), 1, 0,
                    keys)
    return np.count_nonzero(keys[:, :, 0] >= 0, axis=0).reshape(grid.shape)


def capture_volume(cameras: list[CameraModel], height: float, cell: float,
                   min_cameras: int | None = None, extent: float = 20.0
                   ) -> tuple[GridSpec, np.ndarray]:
    """The cells that ``min_cameras`` cameras see together, from the floor to ``height``.

    Parameters
    ----------
    cameras : list of CameraModel
    height : float
        Top of the volume (m); the floor is ``z = 0``.
    cell : float
        Cell edge (m). The box is aligned on multiples of ``cell`` in world coordinates.
    min_cameras : int, optional
        Cameras that must see a cell's centre (default: all of them).
    extent : float
        Largest half-width (m) of the volume searched around the cameras' centroid.

    Returns
    -------
    grid : GridSpec
        The bounding box of the cells seen (edge ``cell``, ``z`` from 0 to ``height``).
    mask : ndarray, shape ``grid.shape``, bool
        The cells seen.

    Raises ValueError when no cell is seen by that many cameras.
    """
    need = len(cameras) if min_cameras is None else int(min_cameras)
    if not 1 <= need <= len(cameras):
        raise ValueError(f'min_cameras must be in 1..{len(cameras)}, got {min_cameras!r}')
    if not height > 0:
        raise ValueError(f'the capture volume height must be positive, got {height!r}')
    nz = max(1, int(np.ceil(height / cell - 1e-9)))
    lo_xy, hi_xy = _seen_footprint(cameras, height, cell, need, extent)
    search = GridSpec([*lo_xy, 0.0], [*hi_xy, nz * cell], cell)
    seen = cameras_seeing(cameras, search) >= need
    if not seen.any():
        raise ValueError(f'no point between the floor and {height} m is seen by {need} cameras')
    ix, iy = (np.flatnonzero(seen.any(axis=axes)) for axes in ((1, 2), (0, 2)))
    lo = search.min_xyz + np.array([ix[0], iy[0], 0]) * cell
    hi = search.min_xyz + np.array([ix[-1] + 1, iy[-1] + 1, nz]) * cell
    return GridSpec(lo, hi, cell), seen[ix[0]:ix[-1] + 1, iy[0]:iy[-1] + 1, :]


def _seen_footprint(cameras, height: float, cell: float, need: int, extent: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Floor-plan box (multiples of ``cell``) of the points below ``height`` that ``need``
    cameras see together and that lie no farther from the point the cameras look at together
    (:func:`occ_msgs_py.rig.convergence_point`) than the farthest camera stands from it, in
    the floor plane (at most ``extent``).

    Not the box of the camera centres: cameras along one wall, or on an arc in front of the
    person, see together a volume that reaches past them (the Utrecht rig's four cameras all
    stand at y < -0.08 m and the person sits at y -0.8 .. 0.6 m). Nor all they see together:
    two cameras side by side see together a cone that runs to the horizon. The footprint is
    found on cells of about 0.4 m, grown by one such cell for the cells whose centre is not
    seen but whose corner is; the caller then works at ``cell`` inside it only. For cameras
    whose axes do not meet (parallel, or one camera) it is all they see together within
    ``extent`` of their centroid. Raises ValueError when no coarse cell is seen by ``need`` cameras.
    """
    centres = np.array([c.center_in_world for c in cameras])
    try:
        aim = convergence_point(cameras)[0][:2]
        reach = min(float(extent),
                    float(np.max(np.linalg.norm(centres[:, :2] - aim, axis=1))))
    except ValueError:
        # parallel axes (cameras side by side, looking the same way) or one camera: no point
        # they look at; all they see together within ``extent`` of them
        aim = centres[:, :2].mean(0)
        reach = float(extent)
    k = max(1, int(np.ceil(0.4 / cell - 1e-9)))
    big = k * cell
    lo = np.floor((aim - reach) / big) * big
    hi = np.ceil((aim + reach) / big) * big
    nz = max(1, int(np.ceil(height / big - 1e-9)))
    coarse = GridSpec([*lo, 0.0], [*hi, nz * big], big)
    seen = (cameras_seeing(cameras, coarse) >= need).any(axis=2)
    xy = coarse.centers().reshape(*coarse.shape, 3)[:, :, 0, :2]
    seen &= np.linalg.norm(xy - aim, axis=2) <= reach + big
    if not seen.any():
        raise ValueError(f'no point between the floor and {height} m is seen by {need} '
                         f'cameras within {reach:.1f} m of where they look')
    ix, iy = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
    first = lo + (np.array([ix[0], iy[0]]) - 1) * big
    last = lo + (np.array([ix[-1], iy[-1]]) + 2) * big
    return np.maximum(first, lo - big), np.minimum(last, hi + big)


@dataclasses.dataclass(frozen=True)
class FollowParams:
    """How the box follows (module docstring); lengths in m.

    Parameters
    ----------
    voxel_size : float
        Fine voxel edge.
    factor : int
        Fine voxels per coarse cell edge (the box is moved in whole coarse cells).
    refine_threshold : float
        As :class:`~occ_fusion.multires.CoarseFineFusion`.
    height : float
        Top of the capture volume.
    min_cameras : int
        Cameras that must see a cell of the volume; 0 = all.
    box_size : tuple of 2 floats
        Box extent along x and y (it spans the whole height).
    search_factor : int
        Search cells per axis are this many coarse cells (2: 8 cm).
    search_period : int
        Frames between two searches of the whole volume (1 = every frame).
    min_voxels : int
        Voxels above ``threshold`` that make the box hold a person.
    follow_step : float
        Move of the person's centre after which the box is recentred.
    threshold : float
        Probability above which a voxel is occupied (the person the box follows, and
        :meth:`FollowingFusion.occupied`).
    """

    voxel_size: float = 0.02
    factor: int = 2
    refine_threshold: float = 0.5
    height: float = 2.2
    min_cameras: int = 0
    box_size: tuple[float, float] = (2.0, 2.0)
    search_factor: int = 2
    search_period: int = 1
    min_voxels: int = 200
    follow_step: float = 0.1
    threshold: float = OCCUPIED


class FollowingFusion:
    """Eq. 1 on a fine box that follows the person through the capture volume (module
    docstring).

    Parameters
    ----------
    cameras : list of CameraModel
    params : FusionParams, optional
    follow : FollowParams, optional
    props : occ_fusion.props.Props, optional
        Static props, for the fine box and the search alike (:class:`CoarseFineFusion`).

    Attributes
    ----------
    volume : GridSpec
        The capture volume's fine lattice (voxel edge ``follow.voxel_size``; never allocated).
    box_grid : GridSpec
        The fine voxels :meth:`fuse` returned last.
    search_grid : GridSpec
        The search cells.
    searched : bool
        Whether the last frame ran the search (then :meth:`search_cells` is fresh).
    """

    def __init__(self, cameras: list[CameraModel], params: FusionParams | None = None,
                 follow: FollowParams | None = None, props=None):
        self.params = params if params is not None else FusionParams()
        self.follow = follow if follow is not None else FollowParams()
        f = self.follow
        if not (isinstance(f.search_factor, (int, np.integer)) and f.search_factor >= 2):
            raise ValueError(f'search_factor must be an integer >= 2, got {f.search_factor!r}')
        if f.search_period < 1:
            raise ValueError(f'search_period must be >= 1, got {f.search_period!r}')
        if len(f.box_size) != 2 or min(f.box_size) <= 0:
            raise ValueError(f'box_size must be two positive lengths, got {f.box_size!r}')
        self.cameras = list(cameras)
        cell = f.voxel_size * f.factor
        search_cell = cell * f.search_factor
        search_grid, search_mask = capture_volume(self.cameras, f.height, search_cell,
                                                  f.min_cameras or None)
        self.search_grid = search_grid
        # the search skips the layers below shadow_height: a person stands above them, and
        # their shadow-tolerant terms over the whole floor cost more than the rest of a search
        search_mask = search_mask.copy()
        search_mask[:, :, :shadow_layers(search_grid, self.params)] = False
        self.volume = GridSpec(search_grid.min_xyz, search_grid.max_xyz, f.voxel_size)
        coarse = GridSpec(search_grid.min_xyz, search_grid.max_xyz, cell)
        need = f.min_cameras or len(self.cameras)
        self.pixels = PixelTerms(self.cameras, self.params)
        shape = np.array(coarse.shape)
        self._box_cells = np.array([*(int(np.ceil(s / cell - 1e-9)) for s in f.box_size),
                                    shape[2]])
        self._box_cells = np.minimum(self._box_cells, shape)
        lo = (shape - self._box_cells) // 2
        self.fine = CoarseFineFusion(self.cameras, self.volume, self.params, f.factor,
                                     f.refine_threshold, pixels=self.pixels,
                                     box=(lo, lo + self._box_cells), min_cameras=need,
                                     props=props)
        self.search = CoarseFineFusion(self.cameras, coarse, self.params, f.search_factor,
                                       OCCUPIED, mask=search_mask, pixels=self.pixels,
                                       box=((0, 0, 0), search_grid.shape), props=props)
        self._search_shape = np.array(search_grid.shape)
        self.box_grid = self.fine.box_grid
        self.frames = 0
        self.searched = False
        self.jumps = 0
        self._search_cells = np.empty(0, dtype=np.int64)
        self._occupied = np.empty(0, dtype=np.int64)
        self._frame = self.fine.last_frame()

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def set_background(self, cam_index: int, model) -> None:
        """Use ``model`` as camera ``cam_index``'s background (eq. 8)."""
        self.pixels.set_background(cam_index, model)

    def fuse(self, images) -> np.ndarray:
        """Eq. 1 on the box from one synchronised set of RGB images (None: a missing camera).

        Returns
        -------
        ndarray, shape ``box_grid.shape``, float32
            As :meth:`CoarseFineFusion.fuse`, on :attr:`box_grid` (read it after this call: the
            box may have moved since the last frame).
        """
        self.pixels.begin_images(images)
        return self._fuse_frame()

    def fuse_silhouettes(self, silhouette_probs) -> np.ndarray:
        """As :meth:`fuse`, from silhouette probabilities."""
        self.pixels.begin_silhouettes(silhouette_probs)
        return self._fuse_frame()

    def occupied(self, threshold: float | None = None) -> np.ndarray:
        """Flat indices (C order of :attr:`box_grid`), ascending, of the last frame's voxels
        above ``threshold`` (default ``follow.threshold``), found among its refined cells."""
        if threshold is None or threshold == self.follow.threshold:
            return self._occupied
        return self._frame.occupied(threshold)

    def search_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """The last search's occupied cells: centres (n, 3) m and probabilities (n,)."""
        cells = self._search_cells
        idx = np.stack(np.unravel_index(cells, self.search_grid.shape), axis=1)
        centres = self.search_grid.min_xyz + (idx + 0.5) * self.search_grid.voxel_size
        p = 1.0 / (1.0 + np.exp(-self._search_log_odds.astype(np.float64)))
        return centres, p.astype(np.float32)

    # -- one frame --------------------------------------------------------------------------
    def _fuse_frame(self) -> np.ndarray:
        f = self.follow
        prob = self.fine.fuse_frame()
        occupied = self.fine.occupied(f.threshold)
        self.searched = (self.frames % f.search_period == 0) or occupied.size < f.min_voxels
        if self.searched:
            cells = self.search.coarse_pass(OCCUPIED).copy()
            self._search_cells = cells
            self._search_log_odds = self.search.coarse_log_odds().copy()
            if occupied.size < f.min_voxels and cells.size:
                target = self._largest_group(cells)
                if self._move_to(target):
                    self.jumps += 1
                    prob = self.fine.fuse_frame()
                    occupied = self.fine.occupied(f.threshold)
        self.box_grid = self.fine.box_grid
        self._frame = self.fine.last_frame()   # valid after the box moves for the next frame
        self._occupied = occupied
        self.frames += 1
        if occupied.size >= f.min_voxels:
            # recentre for the next frame on this frame's person
            idx = np.stack(np.unravel_index(occupied, tuple(self.fine.fine_shape)), axis=1)
            centre = self.box_grid.min_xyz[:2] + (idx[:, :2].mean(axis=0) + 0.5) * f.voxel_size
            box_centre = (self.box_grid.min_xyz[:2] + self.box_grid.max_xyz[:2]) / 2
            if np.max(np.abs(centre - box_centre)) >= f.follow_step:
                self._move_to(centre)
        return prob

    def _largest_group(self, cells: np.ndarray) -> np.ndarray:
        """Centre (x, y, m) of the largest group of search cells, connected in the floor plane
        (8-neighbours), weighted by cells."""
        plan = np.zeros(tuple(self._search_shape[:2]), dtype=np.int32)
        ix, iy, _ = np.unravel_index(cells, self.search_grid.shape)
        np.add.at(plan, (ix, iy), 1)
        labels, n = ndimage.label(plan > 0, structure=np.ones((3, 3), dtype=bool))
        sizes = ndimage.sum(plan, labels, index=np.arange(1, n + 1))
        best = int(np.argmax(sizes)) + 1
        cx, cy = ndimage.center_of_mass(plan, labels, best)
        return self.search_grid.min_xyz[:2] + (np.array([cx, cy]) + 0.5) * \
            self.search_grid.voxel_size

    def _move_to(self, centre_xy) -> bool:
        """Put the box's centre at ``centre_xy`` (m; whole coarse cells, inside the volume);
        False when it is there already."""
        cell = self.fine.cell_grid.voxel_size
        size = self._box_cells
        lo_xy = np.round((np.asarray(centre_xy) - self.volume.min_xyz[:2]) / cell
                         - size[:2] / 2).astype(np.int64)
        lo = np.array([*lo_xy, 0])
        lo = np.clip(lo, 0, self.fine.cell_shape - size)
        if np.array_equal(lo, self.fine.box_lo):
            return False
        self.fine.set_box(lo, lo + size)
        return True
