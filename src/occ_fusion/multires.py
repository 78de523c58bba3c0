"""Coarse-to-fine occupancy fusion: eq. 1 on coarse cells first, the fine voxels only where a
coarse cell may be occupied.

Why
---
In a 2 m cube at 2 cm the person fills about 1 % of the voxels, and the full grid
(:class:`occ_fusion.fusion.OccupancyFusion`) spends nearly all its time proving the other 99 %
empty: every pixel term of every camera's region of interest, a 32 MB table streamed, a million
sigmoids. Here a frame is

1. **coarse pass**: eq. 1 at the centre of every coarse cell (``factor`` fine voxels a side,
   4 cm by default), camera by camera, with an early exit: the log-odds of eq. 1 is
   ``logit(prior) + sum_i d_i`` and every pixel term is at most ``d_max = max_t d(t)``
   (``log(f1 / f0)`` for the background front end), so after some cameras the log-odds is at
   most ``acc + (cameras left that see the cell) * d_max``. A cell whose bound falls below
   ``logit(refine_threshold)`` is dropped there: its probability is below the threshold
   whatever the other cameras say. The first camera in the order (the most different viewing
   directions first) drops every cell outside its silhouette's cone;
2. **refinement**: the cells whose coarse probability is at least ``refine_threshold`` and
   their 26 neighbours (a limb thinner than a coarse cell can miss the centre of its cell but
   not of all its neighbours) get their ``factor**3`` fine voxels, eq. 1 exactly as in the full
   grid (the same pixel, the same terms, the same sum);
3. every other fine voxel holds **0**: "not evaluated, its cell and the cells around it have a
   coarse probability below ``refine_threshold``".

Pixel terms are computed only where a table looks: per camera the image is cut into tiles of 8
rows x 32 columns, and a tile's pixel terms (eqs. 2-8, or the shadow-tolerant term of the lowest
layers) are computed the first time a voxel of the frame reads a pixel of it, then read from the
buffer (the same branch-free arithmetic as the full grid's per-image pass, tile by tile). Tables
hold pixel keys (:mod:`occ_fusion.project`): coarse cells' keys for the whole lattice, fine
voxels' keys per refined cell, computed the first time the cell is refined and kept.

The fine voxels that are evaluated equal the full grid's (the reference equality test holds for
them): the same pixels, the cameras summed in the same order, the same float32 sigmoid; only the
pixel terms of a tile may round differently from the full grid's whole-row pass (fastmath vector
code: 1 ulp in under 1 % of the eq. 8 terms, up to 1.4e-5 in a third of the shadow-tolerant
ones), which moves a probability by at most 2e-6. A fine voxel above a threshold can be missed
only if its whole 3 x 3 x 3 neighbourhood of coarse centres scores below ``refine_threshold``:
on three synthetic sequences the benchmark does not use (CMU 131_01 clean and hard, 05_16 hard,
8 frames each, 8 cameras, 3.2 m x 3.2 m at 2 cm), of about 7000 voxels above 0.5 per frame, 0 to
8 (mean 1.5) were missed or gained with ``refine_threshold`` 0.5, 0 to 1 with 0.3; the IoU
against the truth moved by less than 1e-4 either way. 0.5 is the default because the first
camera then already drops every cell it sees as background (with 0.3 it takes two: a second pass
over every cell). Window sides ``k > 1`` and the silhouette front end compute each camera's
pixel terms densely (the window sums need the neighbours) and then read them the same way.

The lattice may be larger than the part that is fused (:meth:`CoarseFineFusion.set_box`): a
fine box that follows the person in a room (:mod:`occ_fusion.follow`) fuses only the coarse
cells of the box, and the tables of the rest cost memory, not time.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numba
import numpy as np

import occ_msgs_py.jit  # noqa: F401  (numba threading layer, before any kernel runs)
from occ_fusion.background import RGB2YUV, YUV_OFFSET, BackgroundModel, check_rgb
from occ_fusion.fusion import (
    _PHI_LO,
    _PHI_STEPS,
    _T_LO,
    _T_STEPS,
    FusionParams,
    _fix_narrow,
    _image_logit,
    _image_logit_shadow,
    _lookup,
    _sigmoid_in_place,
    _silhouette_log_ratio,
    background_terms,
    log_normal_cdf_table,
    log_ratio_table,
    shadow_layers,
    shadow_terms,
    silhouette_formation,
    silhouette_log_ratio,
)
from occ_fusion.grid import GridSpec
from occ_fusion.project import LOW_BIT, RigArrays, pitch_shift, project_lattice
from occ_fusion.props import Props
from occ_msgs_py.camera import CameraModel

#: Tiles of 2**TILE_ROW_SHIFT rows x 2**TILE_COL_SHIFT columns: the unit in which pixel terms
#: are computed (rows of 32 keep the image pass as fast as over the whole image: 6.4 ns per pixel
#: against 10 ns with 16 x 16 tiles, one core of the project's machine).
TILE_ROW_SHIFT = 3
TILE_COL_SHIFT = 5
TILE_ROWS = 1 << TILE_ROW_SHIFT
TILE_COLS = 1 << TILE_COL_SHIFT
_KEY_MASK = LOW_BIT - 1


# -- pixel terms, one tile at a time -------------------------------------------------------------
@numba.njit(nogil=True, fastmath=True, cache=True)
def _fill_tile(tr, tc, rgb, mean, inv_sigma, log_const, m, o, table, t_lo, steps, out):
    """d of eqs. 2-8 for the pixels of tile ``(tr, tc)`` (the arithmetic of
    :func:`occ_fusion.fusion._image_logit`)."""
    h, w = rgb.shape[0], rgb.shape[1]
    r0 = tr << TILE_ROW_SHIFT
    c0 = tc << TILE_COL_SHIFT
    r1 = min(r0 + TILE_ROWS, h)
    c1 = min(c0 + TILE_COLS, w)
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    o0, o1, o2 = o[0], o[1], o[2]
    half = np.float32(0.5)
    for r in range(r0, r1):
        for c in range(c0, c1):
            red = np.float32(rgb[r, c, 0])
            green = np.float32(rgb[r, c, 1])
            blue = np.float32(rgb[r, c, 2])
            z0 = (m00 * red + m01 * green + m02 * blue + o0 - mean[r, c, 0]) * inv_sigma[r, c, 0]
            z1 = (m10 * red + m11 * green + m12 * blue + o1 - mean[r, c, 1]) * inv_sigma[r, c, 1]
            z2 = (m20 * red + m21 * green + m22 * blue + o2 - mean[r, c, 2]) * inv_sigma[r, c, 2]
            out[r, c] = log_const[r, c] + half * (z0 * z0 + z1 * z1 + z2 * z2)
        for c in range(c0, c1):
            out[r, c] = _lookup(table, out[r, c], t_lo, steps)


@numba.njit(nogil=True, cache=True)
def _narrow_logit(rgb, m_hat, m_norm, inv_sigma, log_const, alpha_lo, alpha_hi, m64, r, c):
    """Exact ``t`` of the shadow-tolerant term at one pixel of short brightness segment (the
    arithmetic of :func:`occ_fusion.fusion._fix_narrow`, float64, no fastmath)."""
    rs2 = 1.0 / math.sqrt(2.0)
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)
    z0 = (m64[0, 0] * np.float64(rgb[r, c, 0]) + m64[0, 1] * np.float64(rgb[r, c, 1])
          + m64[0, 2] * np.float64(rgb[r, c, 2])) * inv_sigma[r, c, 0]
    z1 = (m64[1, 0] * np.float64(rgb[r, c, 0]) + m64[1, 1] * np.float64(rgb[r, c, 1])
          + m64[1, 2] * np.float64(rgb[r, c, 2])) * inv_sigma[r, c, 1]
    z2 = (m64[2, 0] * np.float64(rgb[r, c, 0]) + m64[2, 1] * np.float64(rgb[r, c, 1])
          + m64[2, 2] * np.float64(rgb[r, c, 2])) * inv_sigma[r, c, 2]
    along = z0 * m_hat[r, c, 0] + z1 * m_hat[r, c, 1] + z2 * m_hat[r, c, 2]
    d_perp2 = max(z0 * z0 + z1 * z1 + z2 * z2 - along * along, 0.0)
    mn = np.float64(m_norm[r, c])
    a = alpha_lo * mn - along
    b = alpha_hi * mn - along
    width = mn * (alpha_hi - alpha_lo)
    if width < 1e-6:
        cdf = -half_log_2pi - 0.125 * (a + b) * (a + b) + math.log(max(width, 1e-300))
    else:
        if a + b > 0.0:
            lo, hi = -b, -a
        else:
            lo, hi = a, b
        cdf = math.log(max(0.5 * (math.erfc(-hi * rs2) - math.erfc(-lo * rs2)), 1e-300))
    return np.float32(np.float64(log_const[r, c]) + 0.5 * d_perp2 - cdf)


@numba.njit(nogil=True, fastmath=True, cache=True)
def _fill_tile_shadow(tr, tc, rgb, m_hat, m_norm, inv_sigma, log_const, narrow, alpha_lo,
                      alpha_hi, m, m64, phi, table, t_lo, steps, out):
    """d with the shadow-tolerant background term for tile ``(tr, tc)`` (the arithmetic of
    :func:`occ_fusion.fusion._image_logit_shadow`, then the exact term where ``narrow``)."""
    h, w = rgb.shape[0], rgb.shape[1]
    r0 = tr << TILE_ROW_SHIFT
    c0 = tc << TILE_COL_SHIFT
    r1 = min(r0 + TILE_ROWS, h)
    c1 = min(c0 + TILE_COLS, w)
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    lo32 = np.float32(alpha_lo)
    hi32 = np.float32(alpha_hi)
    phi_lo = np.float32(_PHI_LO)
    phi_steps = np.float32(_PHI_STEPS)
    half = np.float32(0.5)
    for r in range(r0, r1):
        for c in range(c0, c1):
            red = np.float32(rgb[r, c, 0])
            green = np.float32(rgb[r, c, 1])
            blue = np.float32(rgb[r, c, 2])
            z0 = (m00 * red + m01 * green + m02 * blue) * inv_sigma[r, c, 0]
            z1 = (m10 * red + m11 * green + m12 * blue) * inv_sigma[r, c, 1]
            z2 = (m20 * red + m21 * green + m22 * blue) * inv_sigma[r, c, 2]
            along = z0 * m_hat[r, c, 0] + z1 * m_hat[r, c, 1] + z2 * m_hat[r, c, 2]
            d_perp2 = max(z0 * z0 + z1 * z1 + z2 * z2 - along * along, np.float32(0.0))
            mn = m_norm[r, c]
            cdf = (_lookup(phi, hi32 * mn - along, phi_lo, phi_steps)
                   + _lookup(phi, along - lo32 * mn, phi_lo, phi_steps))
            out[r, c] = log_const[r, c] + half * d_perp2 - cdf
        for c in range(c0, c1):
            if narrow[r, c]:
                out[r, c] = _narrow_logit(rgb, m_hat, m_norm, inv_sigma, log_const, alpha_lo,
                                          alpha_hi, m64, r, c)
        for c in range(c0, c1):
            out[r, c] = _lookup(table, out[r, c], t_lo, steps)


# -- the passes ----------------------------------------------------------------------------------
@numba.njit(nogil=True, cache=True)
def _count_seeing(keys, active, out):
    """out[c] = number of active cameras that see cell ``c`` (``keys[i, c] >= 0``)."""
    m = keys.shape[0]
    for c in range(out.size):
        k = 0
        for i in range(m):
            if active[i] and keys[i, c] >= 0:
                k += 1
        out[c] = k


@numba.njit(nogil=True, fastmath=True, cache=True)
def _coarse_first_pass(keys_i, cells, alive, acc, rem, seeing, prior_logit, d_max, threshold,
                       shift, frame, px, sx, consts, alpha_lo, alpha_hi):
    """The first camera of the coarse pass over ``cells``: the cells whose bound reaches
    ``threshold`` into ``alive``, their ``acc = logit(prior) + d`` and ``rem`` (the other active
    cameras that see the cell; ``seeing`` counts them all) at the same positions of ``acc`` and
    ``rem`` (kept cells' state is compact: the later passes read it in order); returns how
    many."""
    rgb, mean, inv_sigma, log_const, buf, tiles = px
    m_hat, m_norm, s_inv, s_const, narrow, sbuf, stiles = sx
    m, m64, o, table, phi, t_lo, steps = consts
    col_mask = (1 << shift) - 1
    kept = 0
    for n in range(cells.size):
        c = cells[n]
        key = keys_i[c]
        a = prior_logit
        left = seeing[c]
        if key >= 0:
            k = key & _KEY_MASK
            r = k >> shift
            col = k & col_mask
            tr = r >> TILE_ROW_SHIFT
            tc = col >> TILE_COL_SHIFT
            if key & LOW_BIT:
                if stiles[tr, tc] != frame:
                    _fill_tile_shadow(tr, tc, rgb, m_hat, m_norm, s_inv, s_const, narrow,
                                      alpha_lo, alpha_hi, m, m64, phi, table, t_lo, steps, sbuf)
                    stiles[tr, tc] = frame
                d = sbuf[r, col]
            else:
                if tiles[tr, tc] != frame:
                    _fill_tile(tr, tc, rgb, mean, inv_sigma, log_const, m, o, table, t_lo,
                               steps, buf)
                    tiles[tr, tc] = frame
                d = buf[r, col]
            a += d
            left -= 1
        if a + left * d_max >= threshold:
            acc[kept] = a
            rem[kept] = left
            alive[kept] = c
            kept += 1
    return kept


@numba.njit(nogil=True, fastmath=True, cache=True)
def _coarse_camera_pass(keys_i, alive, n_alive, acc, rem, d_max, threshold, shift, frame, px,
                        sx, consts, alpha_lo, alpha_hi):
    """Add camera ``i``'s term to the cells ``alive[:n_alive]`` (their log-odds ``acc[:n_alive]``
    and cameras left ``rem[:n_alive]``) and keep, compacted in place in the same order, those
    whose bound ``acc + rem * d_max`` is still at least ``threshold``; returns how many.

    ``px``: the image, background constants, buffer and tile stamps of the eq. 8 term; ``sx``:
    those of the shadow-tolerant term (keys with :data:`LOW_BIT`). The pixel lookup is written
    out here and in :func:`_fine_camera_pass` rather than in an inlined helper: numba compiled
    the helper's two tile branches into a loop 15x slower.
    """
    rgb, mean, inv_sigma, log_const, buf, tiles = px
    m_hat, m_norm, s_inv, s_const, narrow, sbuf, stiles = sx
    m, m64, o, table, phi, t_lo, steps = consts
    col_mask = (1 << shift) - 1
    kept = 0
    for n in range(n_alive):
        c = alive[n]
        key = keys_i[c]
        if key >= 0:
            k = key & _KEY_MASK
            r = k >> shift
            col = k & col_mask
            tr = r >> TILE_ROW_SHIFT
            tc = col >> TILE_COL_SHIFT
            if key & LOW_BIT:
                if stiles[tr, tc] != frame:
                    _fill_tile_shadow(tr, tc, rgb, m_hat, m_norm, s_inv, s_const, narrow,
                                      alpha_lo, alpha_hi, m, m64, phi, table, t_lo, steps, sbuf)
                    stiles[tr, tc] = frame
                d = sbuf[r, col]
            else:
                if tiles[tr, tc] != frame:
                    _fill_tile(tr, tc, rgb, mean, inv_sigma, log_const, m, o, table, t_lo,
                               steps, buf)
                    tiles[tr, tc] = frame
                d = buf[r, col]
            a = acc[n] + d
            left = rem[n] - 1
        else:
            a = acc[n]
            left = rem[n]
        if a + left * d_max >= threshold:
            alive[kept] = c
            acc[kept] = a
            rem[kept] = left
            kept += 1
    return kept


@numba.njit(nogil=True, cache=True)
def _mark_refined(alive, n_alive, shape, box_lo, box_hi, mark):
    """Mark, in the box-local array ``mark``, every cell of ``alive[:n_alive]`` and its 26
    neighbours that lie in the box ``[box_lo, box_hi)`` (cells)."""
    ny, nz = shape[1], shape[2]
    bny = box_hi[1] - box_lo[1]
    bnz = box_hi[2] - box_lo[2]
    for n in range(n_alive):
        c = alive[n]
        cx = c // (ny * nz)
        cy = (c // nz) % ny
        cz = c % nz
        for x in range(max(cx - 1, box_lo[0]), min(cx + 2, box_hi[0])):
            for y in range(max(cy - 1, box_lo[1]), min(cy + 2, box_hi[1])):
                for z in range(max(cz - 1, box_lo[2]), min(cz + 2, box_hi[2])):
                    mark[((x - box_lo[0]) * bny + (y - box_lo[1])) * bnz + (z - box_lo[2])] = 1


@numba.njit(nogil=True, cache=True)
def _collect_marked(mark, shape, box_lo, box_hi, slot_of, out_cells, out_new):
    """Cells (lattice flat indices, C order) marked in ``mark``; also those without a slot in
    ``slot_of``. Returns ``(count, new_count)``."""
    ny, nz = shape[1], shape[2]
    bny = box_hi[1] - box_lo[1]
    bnz = box_hi[2] - box_lo[2]
    n = 0
    n_new = 0
    for j in range(mark.size):
        if mark[j]:
            lz = j % bnz
            ly = (j // bnz) % bny
            lx = j // (bny * bnz)
            c = ((lx + box_lo[0]) * ny + (ly + box_lo[1])) * nz + (lz + box_lo[2])
            out_cells[n] = c
            n += 1
            if slot_of[c] < 0:
                out_new[n_new] = c
                n_new += 1
    return n, n_new


@numba.njit(nogil=True, fastmath=True, cache=True)
def _fine_camera_pass(slots, n_cells, fine_keys_i, facc, shift, frame, px, sx, consts, alpha_lo,
                      alpha_hi):
    """Add camera ``i``'s term to every fine voxel of the refined cells (arguments as
    :func:`_coarse_camera_pass`)."""
    rgb, mean, inv_sigma, log_const, buf, tiles = px
    m_hat, m_norm, s_inv, s_const, narrow, sbuf, stiles = sx
    m, m64, o, table, phi, t_lo, steps = consts
    col_mask = (1 << shift) - 1
    s_count = fine_keys_i.shape[1]
    for n in range(n_cells):
        s = slots[n]
        for j in range(s_count):
            key = fine_keys_i[s, j]
            if key < 0:
                continue
            k = key & _KEY_MASK
            r = k >> shift
            col = k & col_mask
            tr = r >> TILE_ROW_SHIFT
            tc = col >> TILE_COL_SHIFT
            if key & LOW_BIT:
                if stiles[tr, tc] != frame:
                    _fill_tile_shadow(tr, tc, rgb, m_hat, m_norm, s_inv, s_const, narrow,
                                      alpha_lo, alpha_hi, m, m64, phi, table, t_lo, steps, sbuf)
                    stiles[tr, tc] = frame
                d = sbuf[r, col]
            else:
                if tiles[tr, tc] != frame:
                    _fill_tile(tr, tc, rgb, mean, inv_sigma, log_const, m, o, table, t_lo,
                               steps, buf)
                    tiles[tr, tc] = frame
                d = buf[r, col]
            facc[n, j] += d


@numba.njit(nogil=True, cache=True)
def _scatter(cells, n_cells, prob, shape, factor, fine_lo, fine_shape, grid_hi, out):
    """The refined cells' fine probabilities ``prob`` (n_cells, factor**3) into the box's dense
    array ``out`` (flat, C order of ``fine_shape``, whose voxel 0 is fine voxel ``fine_lo`` of
    the lattice); voxels at or beyond ``grid_hi`` (fine index, the grid's end) are not
    written."""
    ny, nz = shape[1], shape[2]
    fny, fnz = fine_shape[1], fine_shape[2]
    for n in range(n_cells):
        c = cells[n]
        cx = c // (ny * nz)
        cy = (c // nz) % ny
        cz = c % nz
        k = 0
        for dx in range(factor):
            x = cx * factor + dx
            for dy in range(factor):
                y = cy * factor + dy
                for dz in range(factor):
                    z = cz * factor + dz
                    if x < grid_hi[0] and y < grid_hi[1] and z < grid_hi[2]:
                        j = ((x - fine_lo[0]) * fny + (y - fine_lo[1])) * fnz + (z - fine_lo[2])
                        out[j] = prob[n, k]
                    k += 1


@numba.njit(nogil=True, cache=True)
def _clear(cells, n_cells, shape, factor, fine_lo, fine_shape, grid_hi, out):
    """Zero the fine voxels of ``cells`` in ``out`` (the previous frame's refined cells)."""
    ny, nz = shape[1], shape[2]
    fny, fnz = fine_shape[1], fine_shape[2]
    for n in range(n_cells):
        c = cells[n]
        cx = c // (ny * nz)
        cy = (c // nz) % ny
        cz = c % nz
        for dx in range(factor):
            x = cx * factor + dx
            for dy in range(factor):
                y = cy * factor + dy
                for dz in range(factor):
                    z = cz * factor + dz
                    if x < grid_hi[0] and y < grid_hi[1] and z < grid_hi[2]:
                        out[((x - fine_lo[0]) * fny + (y - fine_lo[1])) * fnz
                            + (z - fine_lo[2])] = 0.0


@numba.njit(nogil=True, cache=True)
def _occupied(cells, n_cells, shape, factor, fine_lo, fine_shape, grid_hi, prob, threshold,
              out_index):
    """Fine voxels of the refined cells whose probability in the dense ``prob`` exceeds
    ``threshold``: their flat indices in the box, C order within each cell; returns the count."""
    ny, nz = shape[1], shape[2]
    fny, fnz = fine_shape[1], fine_shape[2]
    count = 0
    for n in range(n_cells):
        c = cells[n]
        cx = c // (ny * nz)
        cy = (c // nz) % ny
        cz = c % nz
        for dx in range(factor):
            x = cx * factor + dx
            for dy in range(factor):
                y = cy * factor + dy
                for dz in range(factor):
                    z = cz * factor + dz
                    if x < grid_hi[0] and y < grid_hi[1] and z < grid_hi[2]:
                        j = ((x - fine_lo[0]) * fny + (y - fine_lo[1])) * fnz + (z - fine_lo[2])
                        if prob[j] > threshold:
                            out_index[count] = j
                            count += 1
    return count


def camera_order(cameras: list[CameraModel]) -> list[int]:
    """Cameras in the order the coarse pass visits them: each next one is the camera whose
    optical axis is farthest (in |cos|) from those already chosen, so that early cameras cut the
    cells from the most different sides."""
    axes = np.array([c.world2cam_R[2] for c in cameras])
    order = [0]
    while len(order) < len(cameras):
        rest = [i for i in range(len(cameras)) if i not in order]
        worst = [max(abs(float(axes[i] @ axes[j])) for j in order) for i in rest]
        order.append(rest[int(np.argmin(worst))])
    return order


class _CameraState:
    """One camera's per-pixel buffers (pixel terms, normal and shadow-tolerant, and the frame
    stamp of each tile) and its background constants."""

    def __init__(self, camera: CameraModel):
        h, w = camera.height, camera.width
        self.shape = (h, w)
        self.shift = pitch_shift(w)
        pitch = 1 << self.shift
        self.buf = np.zeros((h, pitch), dtype=np.float32)
        self.sbuf = np.zeros((h, pitch), dtype=np.float32)
        tiles = ((h + TILE_ROWS - 1) >> TILE_ROW_SHIFT, max(1, pitch >> TILE_COL_SHIFT))
        self.tiles = np.full(tiles, -1, dtype=np.int32)
        self.stiles = np.full(tiles, -1, dtype=np.int32)
        self.background: BackgroundModel | None = None
        self.normal: tuple | None = None   # mean, inv_sigma, log_const
        self.shadow: tuple | None = None   # m_hat, m_norm, inv_sigma, log_const, narrow


_NO_RGB = np.zeros((1, 1, 3), dtype=np.uint8)
_NO_F3 = np.zeros((1, 1, 3), dtype=np.float32)
_NO_F2 = np.zeros((1, 1), dtype=np.float32)
_NO_B = np.zeros((1, 1), dtype=np.bool_)


def logit(p: float) -> float:
    """``log(p / (1 - p))``; +-inf at 1 and 0."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return math.log(p) - math.log1p(-p)


class PixelTerms:
    """The per-pixel side of the model for one rig: background constants, the tables of eq. 2,
    and per camera the buffers of the pixel terms of the current frame, computed tile by tile as
    the lattices read them (module docstring). Several lattices fusing the same frame (a room's
    search lattice and the box, :mod:`occ_fusion.follow`) share one and compute each tile once.

    Parameters
    ----------
    cameras : list of CameraModel
    params : FusionParams
    """

    def __init__(self, cameras: list[CameraModel], params: FusionParams):
        if len(cameras) == 0:
            raise ValueError('the fusion needs at least one camera')
        self.cameras = list(cameras)
        self.params = params
        self.f1, self.f0 = silhouette_formation(params)
        self.prior_logit = logit(params.prior)
        self.table = log_ratio_table(self.f1, self.f0)
        self.u8_table = silhouette_log_ratio(np.arange(256) / 255.0, params).astype(np.float32)
        self.consts = (RGB2YUV.astype(np.float32), RGB2YUV.astype(np.float64),
                       YUV_OFFSET.astype(np.float32), self.table, log_normal_cdf_table(),
                       np.float32(_T_LO), np.float32(_T_STEPS))
        #: every pixel term is at most this: the bound of the coarse pass's early exit
        self.d_max = float(max(self.table.max(), self.u8_table.max(),
                               math.log(self.f1 / self.f0)))
        self.shadow = params.shadow_height > 0.0
        self.states = [_CameraState(c) for c in self.cameras]
        self.frame = 0
        self.active = np.zeros(len(self.cameras), dtype=np.bool_)
        self._args: dict = {}

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def camera_name(self, i: int) -> str:
        name = self.cameras[i].name
        return f'camera {i} ({name})' if name else f'camera {i}'

    def check_count(self, items, what: str):
        if len(items) != self.num_cameras:
            raise ValueError(f'expected {self.num_cameras} {what} (one per camera, None for a '
                             f'missing one), got {len(items)}')

    def set_background(self, cam_index: int, model: BackgroundModel) -> None:
        """Use ``model`` as camera ``cam_index``'s background (eq. 8)."""
        if not 0 <= cam_index < self.num_cameras:
            raise ValueError(f'camera index {cam_index} out of range 0..{self.num_cameras - 1}')
        state = self.states[cam_index]
        if model.shape != state.shape:
            h, w = state.shape
            raise ValueError(f'{self.camera_name(cam_index)}: background model is '
                             f'{model.shape[1]}x{model.shape[0]}, the camera is {w}x{h}')
        state.background = model
        state.normal = background_terms(model)
        if self.shadow:
            state.shadow = shadow_terms(model, self.params)

    # -- one frame --------------------------------------------------------------------------
    def begin_images(self, images) -> None:
        """Start a frame of RGB images (one per camera, None for a missing one)."""
        self.check_count(images, 'images')
        rgbs = []
        for i, image in enumerate(images):
            if image is None:
                rgbs.append(None)
                continue
            rgb = np.ascontiguousarray(check_rgb(image, self.camera_name(i),
                                                 self.states[i].shape))
            if self.states[i].normal is None:
                raise ValueError(f'{self.camera_name(i)}: no background model; call '
                                 'set_background() first')
            rgbs.append(rgb)
        self.frame += 1
        for i, rgb in enumerate(rgbs):
            if rgb is not None and self.params.k > 1:
                self._dense_image_terms(i, rgb)
        self._start(rgbs, silhouettes=False)

    def begin_silhouettes(self, silhouette_probs) -> None:
        """Start a frame of silhouette probabilities (the second front end)."""
        self.check_count(silhouette_probs, 'silhouettes')
        terms = [None if s is None else self._silhouette_terms(i, s)
                 for i, s in enumerate(silhouette_probs)]
        self.frame += 1
        for i, d in enumerate(terms):
            if d is not None:
                self._dense(i, d, shadow=False)
        self._start([None if d is None else _NO_RGB for d in terms], silhouettes=True)

    def _start(self, rgbs, silhouettes: bool) -> None:
        self.active = np.array([r is not None for r in rgbs], dtype=np.bool_)
        self._args = {i: self._pixel_args(i, rgb, silhouettes)
                      for i, rgb in enumerate(rgbs) if rgb is not None}

    def args(self, i: int):
        """``(shift, px, sx)`` of active camera ``i`` for the kernels of this module."""
        return self._args[i]

    def _pixel_args(self, i: int, rgb, silhouettes: bool):
        st = self.states[i]
        mean, inv_sigma, log_const = st.normal if st.normal is not None else (_NO_F3, _NO_F3,
                                                                              _NO_F2)
        px = (rgb, mean, inv_sigma, log_const, st.buf, st.tiles)
        m_hat, m_norm, s_inv, s_const, narrow = (st.shadow if st.shadow is not None
                                                 else (_NO_F3, _NO_F2, _NO_F3, _NO_F2, _NO_B))
        if silhouettes:   # one term at every height: the low layers read the same buffer
            sx = (m_hat, m_norm, s_inv, s_const, narrow, st.buf, st.tiles)
        else:
            sx = (m_hat, m_norm, s_inv, s_const, narrow, st.sbuf, st.stiles)
        return st.shift, px, sx

    def _dense(self, i: int, d: np.ndarray, shadow: bool) -> None:
        """Pixel terms of the whole image computed at once (window sums for ``k > 1``, the
        silhouette front end): into the buffer, every tile stamped with this frame."""
        st = self.states[i]
        w = st.shape[1]
        buf = st.sbuf if shadow else st.buf
        k = self.params.k
        if k == 1:
            buf[:, :w] = d
        else:   # pixels outside the image carry no evidence (zero border), as the full grid
            buf[:, :w] = cv2.boxFilter(d, -1, (k, k), normalize=False,
                                       borderType=cv2.BORDER_CONSTANT)
        (st.stiles if shadow else st.tiles)[...] = self.frame

    def _dense_image_terms(self, i: int, rgb: np.ndarray) -> None:
        st = self.states[i]
        m32, _, o, table, phi, t_lo, steps = self.consts
        d = np.empty(st.shape, dtype=np.float32)
        mean, inv_sigma, log_const = st.normal
        _image_logit(rgb, mean, inv_sigma, log_const, m32, o, table, t_lo, steps, 0, 0, d)
        self._dense(i, d, shadow=False)
        if st.shadow is not None:
            m_hat, m_norm, s_inv, s_const, narrow = st.shadow
            lo, hi = float(self.params.shadow_alpha_min), float(self.params.shadow_alpha_max)
            _image_logit_shadow(rgb, m_hat, m_norm, s_inv, s_const, lo, hi, m32, phi, table,
                                t_lo, steps, 0, 0, d)
            rows, cols = np.nonzero(narrow)
            if rows.size:
                _fix_narrow(rgb, m_hat, m_norm, s_inv, s_const, lo, hi, RGB2YUV, table, t_lo,
                            steps, rows, cols, 0, 0, d)
            self._dense(i, d, shadow=True)

    def _silhouette_terms(self, i: int, silhouette) -> np.ndarray:
        s = np.asarray(silhouette)
        name = self.camera_name(i)
        shape = self.states[i].shape
        if s.shape != shape:
            raise ValueError(f'{name}: silhouette must have shape {shape} (H, W), got {s.shape}')
        if s.dtype == np.uint8:
            return self.u8_table[s]
        if s.dtype == np.bool_:
            return self.u8_table[[0, 255]][s.view(np.uint8)]
        if np.issubdtype(s.dtype, np.floating):
            if not (np.all(np.isfinite(s)) and s.min() >= 0.0 and s.max() <= 1.0):
                raise ValueError(f'{name}: silhouette probabilities must lie in [0, 1]')
            d = np.empty(shape, dtype=np.float32)
            _silhouette_log_ratio(np.ascontiguousarray(s, dtype=np.float64), self.f1, self.f0,
                                  d)
            return d
        raise ValueError(f'{name}: silhouette must be float in [0, 1], bool or uint8 0..255, '
                         f'got dtype {s.dtype}')


class CoarseFineFusion:
    """The occupancy grid of eq. 1, coarse to fine (module docstring).

    Parameters
    ----------
    cameras : list of CameraModel
    grid : GridSpec
        The fine grid (voxel edge and extent). Its coarse cells are ``factor`` voxels a side
        from ``grid.min_xyz``; a last partial cell along an axis keeps only the voxels inside.
    params : FusionParams, optional
    factor : int
        Fine voxels per coarse cell edge, >= 2 (2: 4 cm cells on a 2 cm grid). The full grid
        without a coarse pass is :class:`~occ_fusion.fusion.OccupancyFusion`.
    refine_threshold : float
        Coarse probability from which a cell and its 26 neighbours are refined, in (0, 1).
    mask : array-like of bool, shape (number of cells,), optional
        Cells that may be fused at all (a capture volume; C order of :attr:`cell_grid`);
        default every cell.
    pixels : PixelTerms, optional
        Shared with another lattice of the same rig and parameters; default its own.
    box : (lo, hi), optional
        The first :meth:`set_box` (default the whole lattice).
    min_cameras : int
        Cells whose centre fewer cameras see are never fused either (0: no such limit).
    props : Props, optional
        Static props (:mod:`occ_fusion.props`): fine voxels inside one hold 0, and a camera whose
        line of sight to a cell or voxel crosses a prop carries no evidence about it.

    Attributes
    ----------
    cell_grid : GridSpec
        The coarse cells (edge ``factor * grid.voxel_size``).
    box_grid : GridSpec
        The fine voxels :meth:`fuse` returns (the whole grid unless :meth:`set_box`).
    refined_cells, coarse_cells : int
        After a frame: cells refined, and cells whose coarse probability reached the threshold.
    """

    def __init__(self, cameras: list[CameraModel], grid: GridSpec,
                 params: FusionParams | None = None, factor: int = 2,
                 refine_threshold: float = 0.5, mask=None, pixels: PixelTerms | None = None,
                 box=None, min_cameras: int = 0, props: Props | None = None):
        self.params = params if params is not None else FusionParams()
        if not (isinstance(factor, (int, np.integer)) and factor >= 2):
            raise ValueError(f'coarse factor must be an integer >= 2, got {factor!r}')
        if not 0.0 < refine_threshold < 1.0:
            raise ValueError(f'refine_threshold must be in (0, 1), got {refine_threshold!r}')
        self.pixels = pixels if pixels is not None else PixelTerms(cameras, self.params)
        if pixels is not None and (pixels.params != self.params
                                   or len(pixels.cameras) != len(cameras)):
            raise ValueError('the shared pixel terms belong to other parameters or another rig')
        self.cameras = list(cameras)
        self.grid = grid
        self.factor = int(factor)
        self.refine_threshold = float(refine_threshold)
        fine_shape = np.array(grid.shape, dtype=np.int64)
        self._grid_hi = fine_shape
        self.cell_shape = -(-fine_shape // self.factor)
        self.num_cells = int(np.prod(self.cell_shape))
        self.cell_grid = GridSpec(grid.min_xyz, grid.min_xyz + self.cell_shape * self.factor
                                  * grid.voxel_size, self.factor * grid.voxel_size)
        self.fine_low_layers = shadow_layers(grid, self.params)
        self.cell_low_layers = shadow_layers(self.cell_grid, self.params)
        self._rig = RigArrays(self.cameras)
        m = len(self.cameras)
        keys = np.empty((m, self.num_cells, 1), dtype=np.int32)
        project_lattice(*self._rig.args(), self.cell_grid.min_xyz, self.cell_grid.voxel_size,
                        np.arange(self.num_cells, dtype=np.int64), self.cell_shape, 1,
                        self.cell_low_layers, keys)
        self._cell_keys = keys.reshape(m, self.num_cells)
        self._mask = None
        if mask is not None:
            self._mask = np.asarray(mask, dtype=bool).reshape(-1)
            if self._mask.size != self.num_cells:
                raise ValueError(f'mask has {self._mask.size} cells, the lattice has '
                                 f'{self.num_cells}')
        if min_cameras > 0:
            seen = np.count_nonzero(self._cell_keys >= 0, axis=0) >= min_cameras
            self._mask = seen if self._mask is None else self._mask & seen
        # props after min_cameras: a cell a prop hides from some cameras is still fused
        self.props = props if props is not None and len(props) else None
        self._cell_inside = None
        self._fine_inside = np.zeros((0, self.factor ** 3), dtype=bool)
        if self.props is not None:
            self.props.check_cameras(self.cameras)
            centres = self.cell_grid.centers()
            self._cell_inside = self.props.inside(centres)
            self._hide(self._cell_keys, centres)
        self._order = camera_order(self.cameras)
        # fine keys of refined cells, computed the first time a cell is refined and kept
        self._slot_of = np.full(self.num_cells, -1, dtype=np.int32)
        self._fine_keys = np.empty((m, 0, self.factor ** 3), dtype=np.int32)
        self._slot_cells = np.empty(0, dtype=np.int64)
        self._slots_used = 0
        self.table_resets = 0
        self._acc = np.zeros(0, dtype=np.float32)   # per kept cell of the coarse pass
        self._rem = np.zeros(0, dtype=np.int8)
        self._seeing_cache: dict[bytes, np.ndarray] = {}
        self._facc = np.empty((0, self.factor ** 3), dtype=np.float32)
        self.refined_cells = 0
        self.coarse_cells = 0
        self.set_box(*(box if box is not None else ((0, 0, 0), self.cell_shape)))

    # -- geometry ---------------------------------------------------------------------------
    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    def set_box(self, lo_cells, hi_cells) -> None:
        """Fuse only the cells ``[lo, hi)`` (cell indices per axis, clipped to the lattice);
        :meth:`fuse` then returns the fine voxels of that box, :attr:`box_grid`."""
        lo = np.clip(np.asarray(lo_cells, dtype=np.int64), 0, self.cell_shape - 1)
        hi = np.clip(np.asarray(hi_cells, dtype=np.int64), lo + 1, self.cell_shape)
        self.box_lo, self.box_hi = lo, hi
        ix, iy, iz = (np.arange(a, b, dtype=np.int64) for a, b in zip(lo, hi, strict=True))
        cells = ((ix[:, None, None] * self.cell_shape[1] + iy[None, :, None])
                 * self.cell_shape[2] + iz[None, None, :]).reshape(-1)
        if self._mask is not None:
            cells = cells[self._mask[cells]]
        self._box_cells = np.ascontiguousarray(cells)
        self._alive = np.empty(cells.size, dtype=np.int64)
        self._acc = np.empty(cells.size, dtype=np.float32)
        self._rem = np.empty(cells.size, dtype=np.int8)
        self._n_alive = 0
        self._mark = np.zeros(int(np.prod(hi - lo)), dtype=np.uint8)
        self._cells_buf = np.empty(self._mark.size, dtype=np.int64)
        self._new_buf = np.empty(self._mark.size, dtype=np.int64)
        self.fine_lo = lo * self.factor
        fine_hi = np.minimum(hi * self.factor, self._grid_hi)
        self.fine_shape = fine_hi - self.fine_lo
        v = self.grid.voxel_size
        self.box_grid = GridSpec(self.grid.min_xyz + self.fine_lo * v,
                                 self.grid.min_xyz + fine_hi * v, v)
        self._out = np.zeros(int(np.prod(self.fine_shape)), dtype=np.float32)
        self._cells = np.empty(0, dtype=np.int64)

    # -- model ------------------------------------------------------------------------------
    def set_background(self, cam_index: int, model: BackgroundModel) -> None:
        """Use ``model`` as camera ``cam_index``'s background (eq. 8)."""
        self.pixels.set_background(cam_index, model)

    def background(self, cam_index: int) -> BackgroundModel | None:
        return self.pixels.states[cam_index].background

    # -- fusion -----------------------------------------------------------------------------
    def fuse(self, images) -> np.ndarray:
        """Occupancy probability from one synchronised set of images (eq. 1, coarse to fine).

        Parameters
        ----------
        images : list of (ndarray, shape (H, W, 3), uint8 RGB) or None
            One per camera, in the rig's order; None for a missing camera.

        Returns
        -------
        ndarray, shape of :attr:`box_grid` (the grid's unless :meth:`set_box`), float32
            ``p(G_X = 1 | I, B)`` at the fine voxels of refined cells, 0 at the others (module
            docstring). An internal buffer, overwritten by the next call.
        """
        self.pixels.begin_images(images)
        return self.fuse_frame()

    def fuse_silhouettes(self, silhouette_probs) -> np.ndarray:
        """Occupancy probability from per-pixel silhouette probabilities (the second front
        end, as :meth:`OccupancyFusion.fuse_silhouettes`), coarse to fine."""
        self.pixels.begin_silhouettes(silhouette_probs)
        return self.fuse_frame()

    def _seeing(self, active: np.ndarray) -> np.ndarray:
        """Per cell, the active cameras that see it (cached per set of active cameras)."""
        key = active.tobytes()
        seeing = self._seeing_cache.get(key)
        if seeing is None:
            if len(self._seeing_cache) > 8:
                self._seeing_cache.clear()
            seeing = np.empty(self.num_cells, dtype=np.int8)
            _count_seeing(self._cell_keys, active, seeing)
            self._seeing_cache[key] = seeing
        return seeing

    def coarse_pass(self, threshold: float | None = None) -> np.ndarray:
        """Step 1 alone on the frame begun in :attr:`pixels`: the cells of the box whose coarse
        probability is at least ``threshold`` (default ``refine_threshold``).

        Returns
        -------
        ndarray, shape (n,), int64
            Their flat indices in :attr:`cell_grid` (C order), ascending. Their log-odds are
            :meth:`coarse_log_odds`.
        """
        px = self.pixels
        acc, rem, alive = self._acc, self._rem, self._alive
        d_max = np.float32(px.d_max)
        t = np.float32(logit(self.refine_threshold if threshold is None else threshold))
        frame = np.int32(px.frame)
        alpha_lo = float(self.params.shadow_alpha_min)
        alpha_hi = float(self.params.shadow_alpha_max)
        order = [i for i in self._order if px.active[i]]
        n_alive = 0
        for k, i in enumerate(order):
            shift, pxa, sxa = px.args(i)
            if k == 0:
                n_alive = _coarse_first_pass(self._cell_keys[i], self._box_cells, alive, acc,
                                             rem, self._seeing(px.active),
                                             np.float32(px.prior_logit), d_max, t, shift,
                                             frame, pxa, sxa, px.consts, alpha_lo, alpha_hi)
            else:
                n_alive = _coarse_camera_pass(self._cell_keys[i], alive, n_alive, acc, rem,
                                              d_max, t, shift, frame, pxa, sxa, px.consts,
                                              alpha_lo, alpha_hi)
        if self._cell_inside is not None and n_alive:
            # a cell whose centre is inside a prop is not the person (its fine voxels outside
            # the prop are still refined as a neighbour of the person's cells)
            keep = ~self._cell_inside[alive[:n_alive]]
            n_alive = int(np.count_nonzero(keep))
            alive[:n_alive] = alive[:keep.size][keep]
            acc[:n_alive] = acc[:keep.size][keep]
            rem[:n_alive] = rem[:keep.size][keep]
        self.coarse_cells = n_alive
        self._n_alive = n_alive
        return alive[:n_alive]

    def coarse_log_odds(self) -> np.ndarray:
        """Coarse log-odds of eq. 1 of the cells the last :meth:`coarse_pass` returned, in its
        order."""
        return self._acc[:self._n_alive]

    def fuse_frame(self) -> np.ndarray:
        """Steps 1-3 on the frame begun in :attr:`pixels` (see :meth:`fuse`)."""
        px = self.pixels
        alive = self.coarse_pass()
        mark = self._mark
        mark[:] = 0
        _mark_refined(alive, alive.size, self.cell_shape, self.box_lo, self.box_hi, mark)
        n_cells, n_new = _collect_marked(mark, self.cell_shape, self.box_lo, self.box_hi,
                                         self._slot_of, self._cells_buf, self._new_buf)
        cells = self._cells_buf[:n_cells].copy()
        new = self._new_buf[:n_new]
        if self._slots_used + n_new > self._slot_limit():
            # a person who walked through a large room left fine tables everywhere: forget them
            # (this frame computes its cells' again) rather than hold the whole room's
            self._slot_of[self._slot_cells[:self._slots_used]] = -1
            self._slots_used = 0
            self.table_resets += 1
            new = cells
        self._assign_slots(new)
        slots = self._slot_of[cells]
        if self._facc.shape[0] < n_cells:
            self._facc = np.empty((max(n_cells, 2 * self._facc.shape[0]), self.factor ** 3),
                                  dtype=np.float32)
        facc = self._facc[:n_cells]
        facc[:] = np.float32(px.prior_logit)
        frame = np.int32(px.frame)
        alpha_lo = float(self.params.shadow_alpha_min)
        alpha_hi = float(self.params.shadow_alpha_max)
        # cameras in index order and numpy's float32 sigmoid, as the full grid: the same
        # voxels get the same bits (the tracker downstream amplifies a last-bit difference)
        for i in range(self.num_cameras):
            if not px.active[i]:
                continue
            shift, pxa, sxa = px.args(i)
            _fine_camera_pass(slots, n_cells, self._fine_keys[i], facc, shift, frame, pxa, sxa,
                              px.consts, alpha_lo, alpha_hi)
        _sigmoid_in_place(facc)
        if self.props is not None:
            facc[self._fine_inside[slots]] = 0.0
        out = self._out
        _clear(self._cells, self._cells.size, self.cell_shape, self.factor, self.fine_lo,
               self.fine_shape, self._grid_hi, out)
        _scatter(cells, n_cells, facc, self.cell_shape, self.factor, self.fine_lo,
                 self.fine_shape, self._grid_hi, out)
        self._cells = cells
        self.refined_cells = n_cells
        return out.reshape(tuple(int(v) for v in self.fine_shape))

    def _slot_limit(self) -> int:
        """Cells whose fine tables are kept at most: those of the box (4 bytes per fine voxel
        and camera: 35 MB for the default 2 m x 2 m x 2.2 m box, 8 cameras)."""
        return max(self._box_cells.size, 1)

    def _assign_slots(self, new_cells: np.ndarray) -> None:
        """Fine keys of the cells refined for the first time, kept for later frames."""
        if new_cells.size == 0:
            return
        s0 = self._slots_used
        need = s0 + new_cells.size
        if need > self._fine_keys.shape[1]:
            cap = min(max(need, 2 * self._fine_keys.shape[1], 4096),
                      max(self._slot_limit(), need))
            grown = np.empty((self.num_cameras, cap, self.factor ** 3), dtype=np.int32)
            grown[:, :s0] = self._fine_keys[:, :s0]
            self._fine_keys = grown
            cells = np.empty(cap, dtype=np.int64)
            cells[:s0] = self._slot_cells[:s0]
            self._slot_cells = cells
            if self.props is not None:
                inside = np.zeros((cap, self.factor ** 3), dtype=bool)
                inside[:s0] = self._fine_inside[:s0]
                self._fine_inside = inside
        # into a C-contiguous array, then copied: a slice of _fine_keys is contiguous or not
        # with the slots' count, and each layout is a kernel of its own to load (occ_fusion.warm)
        keys = np.empty((self.num_cameras, new_cells.size, self.factor ** 3), dtype=np.int32)
        project_lattice(*self._rig.args(), self.grid.min_xyz, self.grid.voxel_size, new_cells,
                        self.cell_shape, self.factor, self.fine_low_layers, keys)
        self._fine_keys[:, s0:need] = keys
        if self.props is not None:
            centres = self._fine_centres(new_cells)
            self._fine_inside[s0:need] = self.props.inside(centres).reshape(new_cells.size, -1)
            self._hide(self._fine_keys[:, s0:need], centres)
        self._slot_of[new_cells] = np.arange(s0, need, dtype=np.int32)
        self._slot_cells[s0:need] = new_cells
        self._slots_used = need

    def _fine_centres(self, cells: np.ndarray) -> np.ndarray:
        """Centres (len(cells) * factor**3, 3) of the fine voxels of ``cells``, in the order of
        their fine keys (C order within each cell)."""
        f = self.factor
        cxyz = np.stack(np.unravel_index(cells, tuple(int(v) for v in self.cell_shape)), axis=1)
        d = np.stack(np.unravel_index(np.arange(f ** 3), (f, f, f)), axis=1)
        idx = (cxyz[:, None, :] * f + d[None, :, :]).reshape(-1, 3)
        return self.grid.min_xyz + (idx + 0.5) * self.grid.voxel_size

    def _hide(self, keys: np.ndarray, centres: np.ndarray) -> None:
        """Camera ``i``'s key of a point is set to -1 (no evidence) where its line of sight to
        the point crosses a prop; ``keys`` (cameras, ...) holds the keys of ``centres`` (n, 3)
        in C order after its first axis (callers: only with props)."""
        keys[self.props.hidden_from(self.cameras, centres).reshape(keys.shape)] = -1

    def occupied(self, threshold: float) -> np.ndarray:
        """Flat indices (C order of :attr:`box_grid`) of the fine voxels of the last frame
        whose probability exceeds ``threshold``, found among the refined cells only.

        Returns
        -------
        ndarray, shape (n,), int64, ascending
        """
        return self.last_frame().occupied(threshold)

    def last_frame(self) -> FineFrame:
        """The last frame's fine voxels, kept valid when the box moves afterwards."""
        return FineFrame(self._cells, self.cell_shape, self.factor, self.fine_lo.copy(),
                         self.fine_shape.copy(), self._grid_hi, self._out, self.box_grid)


@dataclasses.dataclass(frozen=True, eq=False)
class FineFrame:
    """One frame of :class:`CoarseFineFusion`: its box and refined cells.

    Attributes
    ----------
    grid : GridSpec
        The box (:attr:`CoarseFineFusion.box_grid` of that frame).
    probability : ndarray, shape ``grid.shape``, float32
    """

    cells: np.ndarray
    cell_shape: np.ndarray
    factor: int
    fine_lo: np.ndarray
    fine_shape: np.ndarray
    grid_hi: np.ndarray
    flat: np.ndarray
    grid: GridSpec

    @property
    def probability(self) -> np.ndarray:
        return self.flat.reshape(self.grid.shape)

    def occupied(self, threshold: float) -> np.ndarray:
        """Flat indices (C order of :attr:`grid`), ascending, of the voxels above
        ``threshold``, found among the refined cells only."""
        out = np.empty(self.cells.size * self.factor ** 3, dtype=np.int64)
        n = _occupied(self.cells, self.cells.size, self.cell_shape, self.factor, self.fine_lo,
                      self.fine_shape, self.grid_hi, self.flat, np.float32(threshold), out)
        return np.sort(out[:n])
