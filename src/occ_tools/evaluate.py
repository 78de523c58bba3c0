"""Tracker output against ground truth: MPJPE, per-keypoint error, PCK, lost frames, plots.

``occ-mocap eval OUT_DIR SEQ_DIR [--json] [--plot FILE]``
    Compares ``OUT_DIR/keypoints.trc`` with ``SEQ_DIR/ground_truth.trc`` frame by frame (row
    ``i`` = frame ``i``, checked by time; definitions in :mod:`occ_tools.evaluate`), the
    tracker state per frame from ``OUT_DIR/frames.csv`` when present. Prints a table, or with
    ``--json`` one JSON object (``mpjpe_mm``, ``pck50``, ``pck100``, ``lost_frames``,
    ``frames``, ``per_keypoint_mm``, ``pa_mpjpe_mm``, ``bone_length_error_mm``, ``jitter_mm``,
    ``jitter_truth_mm``, ``per_keypoint_bias_mm``, ...); writes ``OUT_DIR/eval.png`` (error
    per frame and per keypoint, bias in the body frame, bone lengths) and ``OUT_DIR/eval.json``.

Pure numpy (and matplotlib, Agg backend, for the plot). The definitions:

- Frames are matched by **frame index**: row ``i`` of the output (``keypoints.trc`` of
  ``occ-mocap run``, one row per capture frame of the bag, in stamp order) is ground-truth frame
  ``i``. :func:`match_frames` checks that the two time columns agree (each relative to its first
  frame, within half a frame period) and raises ``ValueError`` otherwise, so a shifted or
  resampled output is an error, not a silent mismatch. The run must be a finished one of this
  sequence (:func:`check_run_matches`); with ``--partial`` an output shorter than the ground
  truth leaves the remaining frames without output.
- A frame is **lost** when it has no output keypoints (a NaN row: no pose, or no message at all)
  or when the tracker said it was not tracking (``state`` other than ``'tracking'``, from
  ``frames.csv``). Lost frames are counted, never dropped: ``lost_frames`` is their share of
  all ground-truth frames.
- **MPJPE** (mean per-joint position error, mm) is the mean Euclidean distance over the 15
  keypoints of the frames that have output keypoints (a pose given while re-initialising counts
  with its error). ``per_keypoint_mm`` is the same mean per keypoint.
- **PCK@d** is the share of (frame, keypoint) pairs of *all* frames whose error is at most ``d``
  mm; a keypoint of a frame without output counts as a miss. So a tracker cannot improve PCK by
  dropping hard frames.
- **PA-MPJPE**, **bone-length error**, **jitter** (and the truth's), **lag** and the
  **per-keypoint bias in the body frame** (with the MPJPE left once it is removed) are defined
  in :mod:`occ_tools.pose_metrics`; they use the frames with output, as MPJPE does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from occ_msgs_py import topics
from occ_msgs_py.fileio import save_figure_atomic, write_text_atomic
from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.keypoint_smoothing import smooth_centred
from occ_tools.pipeline.outputs import read_frames_csv
from occ_tools.pose_metrics import procrustes_errors, sequence_metrics
from occ_tools.trc import read_trc, write_trc, yup_to_zup, zup_to_yup

PCK_THRESHOLDS_MM = (50.0, 100.0)


def check_keypoint_array(a, name: str) -> np.ndarray:
    """Coerce to float64 shape (F, 15, 3) or raise ``ValueError`` naming ``name``."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (len(KEYPOINT_NAMES), 3):
        raise ValueError(f'{name} must have shape (frames, {len(KEYPOINT_NAMES)}, 3), '
                         f'got {a.shape}')
    return a


def match_frames(out_times, gt_times, period_s: float | None = None) -> np.ndarray:
    """Ground-truth frame index of each output row (row ``i`` -> frame ``i``), checked by time.

    Parameters
    ----------
    out_times, gt_times : array-like, shape (Fo,), (Fg,)
        Seconds, each relative to any origin (both are shifted to start at 0).
    period_s : float, optional
        Frame period, s; default the median ground-truth step.

    Returns
    -------
    ndarray of int, shape (min(Fo, Fg),)

    Raises
    ------
    ValueError
        When the output has more rows than the ground truth, or a row's time differs from its
        frame's by half a period or more.
    """
    to = np.asarray(out_times, dtype=np.float64)
    tg = np.asarray(gt_times, dtype=np.float64)
    if to.ndim != 1 or tg.ndim != 1:
        raise ValueError('frame times must be 1-D')
    if to.size > tg.size:
        raise ValueError(f'the output has {to.size} frames, the ground truth only {tg.size}')
    n = to.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if period_s is None:
        period_s = float(np.median(np.diff(tg))) if tg.size > 1 else 1.0
    dt = np.abs((to - to[0]) - (tg[:n] - tg[0]))
    bad = np.flatnonzero(dt >= 0.5 * period_s)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f'output frame {i} is at {to[i] - to[0]:.4f} s but ground-truth frame '
                         f'{i} at {tg[i] - tg[0]:.4f} s: the two do not line up frame by frame')
    return np.arange(n, dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """Metrics of one run (see the module docstring for the definitions).

    Attributes
    ----------
    frames : int
        Ground-truth frames.
    frames_with_output : int
    lost_frames : float
        Share of frames lost, [0, 1].
    mpjpe_mm : float
        NaN when no frame has output.
    per_keypoint_mm : dict
        Keypoint name -> mean error, mm.
    pck : dict
        Threshold (mm) -> fraction in [0, 1].
    errors_mm : ndarray, shape (frames, 15)
        Per frame and keypoint, NaN where there is no output.
    lost : ndarray of bool, shape (frames,)
    pa_errors_mm : ndarray, shape (frames, 15)
        Per frame and keypoint after the frame's Procrustes alignment, NaN without output.
    sequence : dict
        :func:`occ_tools.pose_metrics.sequence_metrics` (PA-MPJPE, bone lengths, jitter, lag,
        bias in the body frame).
    """

    frames: int
    frames_with_output: int
    lost_frames: float
    mpjpe_mm: float
    per_keypoint_mm: dict
    pck: dict
    errors_mm: np.ndarray
    lost: np.ndarray
    pa_errors_mm: np.ndarray | None = None
    sequence: dict = dataclasses.field(default_factory=dict)

    @property
    def pa_mpjpe_mm(self) -> float:
        v = self.sequence.get('pa_mpjpe_mm')
        return float('nan') if v is None else float(v)

    @property
    def pck50(self) -> float:
        return self.pck[50.0]

    @property
    def pck100(self) -> float:
        return self.pck[100.0]

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-frame arrays except the per-frame mean error)."""
        def num(x):
            return None if not np.isfinite(x) else round(float(x), 6)

        per_frame = np.full(self.frames, np.nan)
        has = np.any(np.isfinite(self.errors_mm), axis=1)
        per_frame[has] = np.nanmean(self.errors_mm[has], axis=1)
        return {
            'mpjpe_mm': num(self.mpjpe_mm),
            'pck50': num(self.pck50),
            'pck100': num(self.pck100),
            'lost_frames': num(self.lost_frames),
            'lost_frame_count': int(self.lost.sum()),
            'frames': self.frames,
            'frames_with_output': self.frames_with_output,
            'per_keypoint_mm': {k: num(v) for k, v in self.per_keypoint_mm.items()},
            'per_frame_mm': [num(v) for v in per_frame],
            **self.sequence,
        }


def evaluate(predicted, ground_truth, not_tracking=None,
             thresholds_mm=PCK_THRESHOLDS_MM) -> Evaluation:
    """Compare predicted keypoints with the ground truth, frame ``i`` with frame ``i``.

    Parameters
    ----------
    predicted : array-like, shape (Fp, 15, 3)
        m, NaN rows for frames without output; ``Fp <= Fg`` (missing tail frames are lost).
    ground_truth : array-like, shape (Fg, 15, 3)
        m. A NaN ground-truth keypoint is left out of every mean and of the PCK denominator.
    not_tracking : array-like of bool, shape (Fp,) or (Fg,), optional
        Frames whose tracker state was not ``'tracking'``.
    thresholds_mm : sequence of float
        PCK thresholds, mm.

    Returns
    -------
    Evaluation
    """
    pred = check_keypoint_array(predicted, 'predicted keypoints')
    gt = check_keypoint_array(ground_truth, 'ground-truth keypoints')
    F = gt.shape[0]
    if pred.shape[0] > F:
        raise ValueError(f'{pred.shape[0]} predicted frames for {F} ground-truth frames')
    full = np.full_like(gt, np.nan)
    full[:pred.shape[0]] = pred
    errors = np.linalg.norm(full - gt, axis=-1) * 1e3           # (F, 15) mm, NaN if missing
    has_output = np.all(np.isfinite(full), axis=(1, 2))
    errors[~has_output] = np.nan
    lost = ~has_output
    if not_tracking is not None:
        nt = np.asarray(not_tracking, dtype=bool)
        if nt.ndim != 1 or nt.size > F:
            raise ValueError(f'not_tracking must have at most {F} entries, got {nt.shape}')
        lost[:nt.size] |= nt
    gt_valid = np.all(np.isfinite(gt), axis=-1)                 # (F, 15)
    scored = errors[has_output[:, None] & gt_valid]
    mpjpe = float(scored.mean()) if scored.size else float('nan')
    per_kp = {}
    for k, name in enumerate(KEYPOINT_NAMES):
        e = errors[has_output & gt_valid[:, k], k]
        per_kp[name] = float(e.mean()) if e.size else float('nan')
    denominator = int(gt_valid.sum())
    pck = {}
    for d in thresholds_mm:
        hits = int(np.sum((errors <= d) & gt_valid))           # NaN <= d is False: a miss
        pck[float(d)] = hits / denominator if denominator else float('nan')
    return Evaluation(frames=F, frames_with_output=int(has_output.sum()),
                      lost_frames=float(lost.mean()) if F else float('nan'), mpjpe_mm=mpjpe,
                      per_keypoint_mm=per_kp, pck=pck, errors_mm=errors, lost=lost,
                      pa_errors_mm=procrustes_errors(full, gt),
                      sequence=sequence_metrics(full, gt))


def plot_evaluation(ev: Evaluation, path, title: str = '', frame_rate: float | None = None
                    ) -> Path:
    """PNG of the evaluation: the error per frame (lost frames shaded), per keypoint (MPJPE and
    PA-MPJPE), each keypoint's bias in the body frame and each segment's length error.

    Written to a temporary name and renamed. Returns the path.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    path = Path(path)
    fig = plt.figure(figsize=(11, 10))
    grid = fig.add_gridspec(3, 2, height_ratios=[3, 2, 2])
    ax_t = fig.add_subplot(grid[0, :])
    ax_k = fig.add_subplot(grid[1, 0])
    ax_b = fig.add_subplot(grid[1, 1])
    ax_s = fig.add_subplot(grid[2, :])
    x = np.arange(ev.frames, dtype=float)
    xlabel = 'frame'
    if frame_rate:
        x = x / frame_rate
        xlabel = 'time (s)'
    per_frame = _frame_means(ev.errors_mm, np.nanmean)
    ax_t.plot(x, per_frame, color='tab:blue', lw=1.2, label='mean over keypoints')
    ax_t.plot(x, _frame_means(ev.errors_mm, np.nanmax), color='tab:orange', lw=0.8, alpha=0.7,
              label='worst keypoint')
    if ev.pa_errors_mm is not None:
        ax_t.plot(x, _frame_means(ev.pa_errors_mm, np.nanmean), color='tab:green', lw=0.9,
                  label='mean after Procrustes alignment')
    step = (x[1] - x[0]) if ev.frames > 1 else 1.0
    for i in np.flatnonzero(ev.lost):
        ax_t.axvspan(x[i] - 0.5 * step, x[i] + 0.5 * step, color='tab:red', alpha=0.2, lw=0)
    for d in PCK_THRESHOLDS_MM:
        ax_t.axhline(d, color='grey', lw=0.6, ls='--')
    ax_t.set_xlabel(xlabel)
    ax_t.set_ylabel('error (mm)')
    seq = ev.sequence

    def mm(key):
        v = seq.get(key)
        return 'n/a' if v is None else f'{v:.1f}'

    mp = f'{ev.mpjpe_mm:.1f}' if np.isfinite(ev.mpjpe_mm) else 'n/a'
    ax_t.set_title((title + ': ' if title else '') + f'MPJPE {mp} mm, PA-MPJPE '
                   f'{mm("pa_mpjpe_mm")} mm, PCK50 {ev.pck50:.2f}, PCK100 {ev.pck100:.2f}, '
                   f'lost {ev.lost.sum()}/{ev.frames} (shaded)\njitter {mm("jitter_mm")} mm '
                   f'(truth {mm("jitter_truth_mm")}), lag {_mm_or_na(seq.get("lag_frames"), 2)} '
                   f'frames, bone length error {mm("bone_length_error_mm")} mm', fontsize=9)
    ax_t.legend(loc='upper right', fontsize=8)
    names = list(ev.per_keypoint_mm)
    idx = np.arange(len(names))
    ax_k.bar(idx - 0.2, np.nan_to_num([ev.per_keypoint_mm[n] for n in names]), 0.4,
             color='tab:blue', label='MPJPE')
    if ev.pa_errors_mm is not None:
        with np.errstate(all='ignore'):
            pa = np.nanmean(ev.pa_errors_mm, axis=0) if np.any(np.isfinite(
                ev.pa_errors_mm)) else np.zeros(len(names))
        ax_k.bar(idx + 0.2, np.nan_to_num(pa), 0.4, color='tab:green', label='PA-MPJPE')
    ax_k.set_xticks(idx, names, rotation=45, ha='right', fontsize=8)
    ax_k.set_ylabel('error (mm)')
    ax_k.legend(fontsize=8)
    bias = np.array([[np.nan if v is None else v for v in seq.get('per_keypoint_bias_mm',
                                                                  {}).get(n, [None] * 3)]
                     for n in names], dtype=float)
    for a, (label, colour) in enumerate((('x forward', 'tab:red'), ('y left', 'tab:green'),
                                         ('z up', 'tab:blue'))):
        ax_b.bar(idx + (a - 1) * 0.27, np.nan_to_num(bias[:, a]), 0.27, color=colour,
                 label=label)
    ax_b.axhline(0.0, color='k', lw=0.6)
    ax_b.set_xticks(idx, names, rotation=45, ha='right', fontsize=8)
    ax_b.set_ylabel('mean error in the body frame (mm)')
    ax_b.legend(fontsize=8)
    segs = seq.get('bone_length_bias_mm', {})
    ax_s.bar(np.arange(len(segs)), [0.0 if v is None else v for v in segs.values()],
             color='tab:purple')
    ax_s.axhline(0.0, color='k', lw=0.6)
    ax_s.set_xticks(np.arange(len(segs)), list(segs), rotation=45, ha='right', fontsize=8)
    ax_s.set_ylabel('length - true length (mm)')
    fig.tight_layout()
    return save_figure_atomic(fig, path, dpi=100)


def _frame_means(errors_mm, reduce) -> np.ndarray:
    """``reduce`` over the keypoints of every frame with output, NaN elsewhere."""
    out = np.full(errors_mm.shape[0], np.nan)
    has = np.any(np.isfinite(errors_mm), axis=1)
    out[has] = reduce(errors_mm[has], axis=1)
    return out


def format_table(ev: Evaluation) -> str:
    """Plain-text table of the metrics, one keypoint per line."""
    def mm(v):
        return f'{v:8.1f}' if np.isfinite(v) else '     n/a'

    lines = [f'frames        {ev.frames} ({ev.frames_with_output} with output)',
             f'lost frames   {ev.lost.sum()} ({100 * ev.lost_frames:.1f} %)',
             f'MPJPE         {mm(ev.mpjpe_mm).strip()} mm',
             f'PCK@50 mm     {ev.pck50:.3f}',
             f'PCK@100 mm    {ev.pck100:.3f}',
             f'PA-MPJPE      {mm(ev.pa_mpjpe_mm).strip()} mm',
             f'bone length   {_mm_or_na(ev.sequence.get("bone_length_error_mm"))} mm off',
             f'jitter        {_mm_or_na(ev.sequence.get("jitter_mm"))} mm (truth '
             f'{_mm_or_na(ev.sequence.get("jitter_truth_mm"))} mm)',
             f'lag           {_mm_or_na(ev.sequence.get("lag_frames"), 2)} frames',
             'per keypoint (mm; bias in the body frame: x forward, y left, z up):']
    bias = ev.sequence.get('per_keypoint_bias_mm', {})
    for name, v in ev.per_keypoint_mm.items():
        b = bias.get(name)
        extra = '' if not b or None in b else '   bias ' + ' '.join(f'{c:+6.1f}' for c in b)
        lines.append(f'  {name:<12}{mm(v)}{extra}')
    return '\n'.join(lines)


def _mm_or_na(value, digits: int = 1) -> str:
    return 'n/a' if value is None else f'{value:.{digits}f}'


# -- occ-mocap eval -------------------------------------------------------------------------------
def check_run_matches(out_dir: Path, seq_dir: Path, out_frames: int, gt_frames: int,
                      partial: bool = False) -> None:
    """Refuse an ``OUT_DIR`` that is no finished run of ``SEQ_DIR``; ``ValueError`` says why.

    A finished run has ``summary.json`` (written last, and ``occ-mocap run`` renames its
    folder into place only when complete). When the bag recorded the sequence it was converted
    from (``summary.json`` ``source.sequence``), that must be ``SEQ_DIR`` (the same folder, or
    one of the same name: a copy). And the run must have one row per ground-truth frame, unless
    ``partial`` (then the frames past the output count as without output).
    """
    summary_path = out_dir / 'summary.json'
    if not summary_path.is_file():
        raise ValueError(f'{out_dir}: no summary.json, so not a finished occ-mocap run (an '
                         'interrupted run leaves no outputs under its final name)')
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f'{summary_path}: unreadable ({exc})') from None
    source = summary.get('source') or {}
    sequence = source.get('sequence')
    if sequence and Path(sequence).resolve() != seq_dir.resolve() \
            and Path(sequence).name != seq_dir.resolve().name:
        raise ValueError(f'{out_dir} was run on {source.get("bag")}, converted from the '
                         f'sequence {sequence}, not {seq_dir}')
    if out_frames != gt_frames and not (partial and out_frames < gt_frames):
        raise ValueError(f'{out_dir} has {out_frames} frames (bag {source.get("bag", "?")}), '
                         f'the ground truth of {seq_dir} {gt_frames}: not a run of this '
                         'sequence' + ('' if partial else
                                       ' (--partial evaluates a run of its first frames)'))


def trc_axes(out_dir) -> str:
    """The axes ``occ-mocap run`` wrote ``keypoints.trc`` in (``summary.json``; 'zup' before
    the option existed or without a summary)."""
    import json

    path = Path(out_dir) / 'summary.json'
    if not path.is_file():
        return 'zup'
    try:
        return str(json.loads(path.read_text()).get('trc_axes', 'zup'))
    except (OSError, ValueError):
        raise ValueError(f'{path}: not valid JSON') from None


def evaluate_run(out_dir, seq_dir, plot_path=None, partial: bool = False, smooth: int = 0):
    """Evaluation of ``OUT_DIR`` against ``SEQ_DIR/ground_truth.trc`` (module docstring).

    With ``smooth`` (an odd number of frames > 1) the keypoints smoothed offline by
    :func:`occ_tools.keypoint_smoothing.smooth_centred` are also written to
    ``OUT_DIR/keypoints_smoothed.trc`` and evaluated: ``(ev, plot, smoothed ev or None)``.
    """
    out_dir, seq_dir = Path(out_dir), Path(seq_dir)
    out_trc = out_dir / 'keypoints.trc'
    gt_trc = seq_dir / 'ground_truth.trc'
    for path in (out_trc, gt_trc):
        if not path.is_file():
            raise ValueError(f'{path} not found')
    out = read_trc(out_trc)
    gt = read_trc(gt_trc)
    check_run_matches(out_dir, seq_dir, len(out.times), len(gt.times), partial)
    for name, data, path in (('output', out, out_trc), ('ground truth', gt, gt_trc)):
        if tuple(data.marker_names) != tuple(topics.KEYPOINT_NAMES):
            raise ValueError(f'{path}: {name} markers {data.marker_names} are not the 15 '
                             f'keypoints {list(topics.KEYPOINT_NAMES)} in that order')
    idx = match_frames(out.times, gt.times, 1.0 / gt.data_rate if gt.data_rate > 0 else None)
    pred = out.in_metres()[idx]
    yup = trc_axes(out_dir) == 'yup'
    if yup:                             # occ-mocap run --trc-axes yup: back to the world's axes
        pred = yup_to_zup(pred)
    not_tracking = None
    frames_csv = out_dir / 'frames.csv'
    if frames_csv.is_file():
        rows = read_frames_csv(frames_csv)
        if len(rows) != len(out.times):
            raise ValueError(f'{frames_csv} has {len(rows)} rows, {out_trc} {len(out.times)}')
        not_tracking = np.array([r['state'] != 'tracking' for r in rows], dtype=bool)
    ev = evaluate(pred, gt.in_metres(), not_tracking)
    plot = plot_evaluation(ev, plot_path or out_dir / 'eval.png', title=seq_dir.name,
                           frame_rate=gt.data_rate)
    smoothed = None
    if smooth and smooth > 1:
        kp = smooth_centred(pred, smooth)
        write_trc(out_dir / 'keypoints_smoothed.trc', zup_to_yup(kp) if yup else kp,
                  topics.KEYPOINT_NAMES,
                  data_rate=out.data_rate, times=out.times[idx])
        smoothed = evaluate(kp, gt.in_metres(), not_tracking)
    return ev, plot, smoothed


def build_eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='occ-mocap eval',
                                description='MPJPE, PCK and lost frames of an occ-mocap run '
                                            "against the sequence's ground_truth.trc.")
    p.add_argument('out_dir', type=Path, help='the --out of occ-mocap run')
    p.add_argument('seq_dir', type=Path, help='the sequence holding ground_truth.trc')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--partial', action='store_true',
                   help='accept a run of only the first frames of the sequence (the rest count '
                        'as frames without output)')
    p.add_argument('--plot', type=Path, default=None,
                   help='PNG to write (default OUT_DIR/eval.png)')
    p.add_argument('--smooth', type=int, default=0, metavar='FRAMES',
                   help='also evaluate the keypoints smoothed offline by a centred (zero-lag) '
                        'mean over this odd number of frames (5 suits 25 fps), written to '
                        'OUT_DIR/keypoints_smoothed.trc; the result goes under "smoothed"')
    return p


def eval_main(argv=None) -> int:
    args = build_eval_parser().parse_args(argv)
    try:
        ev, plot, smoothed = evaluate_run(args.out_dir, args.seq_dir, args.plot, args.partial,
                                          args.smooth)
    except ValueError as exc:
        print(f'occ-mocap eval: {exc}', file=sys.stderr)
        return 2
    result = {**ev.to_dict(), 'plot': str(plot)}
    if smoothed is not None:
        result['smoothed'] = {'window': args.smooth, **{
            k: v for k, v in smoothed.to_dict().items() if k != 'per_frame_mm'}}
    write_text_atomic(Path(args.out_dir) / 'eval.json', json.dumps(result, indent=2) + '\n')
    if args.json:
        compact = {k: v for k, v in result.items() if k != 'per_frame_mm'}
        print(json.dumps(compact))
    else:
        print(format_table(ev))
        if smoothed is not None:
            print(f'smoothed offline ({args.smooth} frames, centred): MPJPE '
                  f'{smoothed.mpjpe_mm:.1f} mm, PA-MPJPE {smoothed.pa_mpjpe_mm:.1f} mm, jitter '
                  f'{smoothed.sequence.get("jitter_mm")} mm')
        print(f'plot: {plot}')
    return 0


if __name__ == '__main__':
    sys.exit(eval_main())
