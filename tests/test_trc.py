"""OpenSim TRC writer/reader: round trip with missing markers, header, bad input."""

import numpy as np
import pytest

from occ_msgs_py.topics import KEYPOINT_NAMES
from occ_tools.trc import read_trc, write_trc


def test_round_trip_with_missing_markers(tmp_path):
    rng = np.random.default_rng(3)
    pos = rng.uniform(-2.0, 2.0, size=(7, len(KEYPOINT_NAMES), 3))
    pos[2, 4] = np.nan            # one missing marker
    pos[6, -1] = np.nan           # the last marker of the last frame (trailing empty fields)
    path = tmp_path / 'gt.trc'
    write_trc(path, pos, KEYPOINT_NAMES, data_rate=25.0)
    data = read_trc(path)
    assert data.marker_names == list(KEYPOINT_NAMES)
    assert data.units == 'm'
    assert data.data_rate == 25.0
    np.testing.assert_array_equal(data.frame_numbers, np.arange(1, 8))
    np.testing.assert_allclose(data.times, np.arange(7) / 25.0, atol=5e-7)
    # Written with 6 decimals: round-off below 0.5 um.
    np.testing.assert_allclose(data.positions, pos, atol=5e-7)
    assert np.isnan(data.positions[2, 4]).all() and np.isnan(data.positions[6, -1]).all()
    assert np.isfinite(data.positions[2, 3]).all()
    lines = path.read_text().splitlines()
    assert lines[0].split('\t')[:3] == ['PathFileType', '4', '(X/Y/Z)']
    header = dict(zip(lines[1].split('\t'), lines[2].split('\t'), strict=True))
    assert header['NumFrames'] == '7' and header['NumMarkers'] == '15'
    assert header['Units'] == 'm' and float(header['DataRate']) == 25.0
    assert lines[4].split('\t')[2:5] == ['X1', 'Y1', 'Z1']
    assert '\tNaN\tNaN\tNaN\t' in lines[5 + 1 + 2]  # frame 3's missing marker
    assert not list(tmp_path.glob('*.part'))


def _opensim_rows(path, num_markers):
    """Data rows as OpenSim's TRCFileAdapter takes them: split on tabs with trailing empty
    fields lost, every row exactly 2 + 3 M fields, each parsed by stod (NaN allowed)."""
    rows = []
    for k, line in enumerate(path.read_text().splitlines()[6:], start=7):
        fields = line.rstrip('\t\r').split('\t')
        assert len(fields) == 2 + 3 * num_markers, f'line {k}: Unexpected number of columns'
        rows.append([float(x) for x in fields])
    return np.array(rows)


def test_missing_last_marker_and_whole_frames_keep_every_column(tmp_path):
    pos = np.ones((4, 3, 3))
    pos[1, -1] = np.nan           # the last marker missing: the row used to end in empty fields
    pos[2] = np.nan               # a whole frame lost
    path = tmp_path / 'lost.trc'
    write_trc(path, pos, ['a', 'b', 'c'], data_rate=50.0)
    rows = _opensim_rows(path, 3)
    assert rows.shape == (4, 11)
    assert np.isnan(rows[1, -3:]).all() and np.isnan(rows[2, 2:]).all()
    assert np.isfinite(rows[3]).all()
    np.testing.assert_array_equal(np.isnan(read_trc(path).positions), np.isnan(pos))


def test_reads_files_with_empty_fields_of_earlier_versions(tmp_path):
    path = tmp_path / 'old.trc'
    write_trc(path, np.ones((2, 2, 3)), ['a', 'b'], data_rate=25.0)
    lines = path.read_text().splitlines()
    lines[6] = '1\t0.000000\t1.0\t1.0\t1.0\t\t\t'   # the old writer's missing last marker
    path.write_text('\n'.join(lines) + '\n')
    data = read_trc(path)
    assert np.isnan(data.positions[0, 1]).all() and np.isfinite(data.positions[0, 0]).all()


def test_zup_to_yup_is_pose2sims_rotation_and_inverts():
    from occ_tools.trc import yup_to_zup, zup_to_yup

    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(zup_to_yup(p), [[2.0, 3.0, 1.0]])  # Y (up) <- z
    np.testing.assert_array_equal(yup_to_zup(zup_to_yup(p)), p)
    M = zup_to_yup(np.eye(3))       # rows: the images of x, y, z
    assert np.isclose(np.linalg.det(M), 1.0)


def test_units_conversion(tmp_path):
    path = tmp_path / 'mm.trc'
    write_trc(path, np.full((2, 1, 3), 1500.0), ['a'], 100.0, units='mm')
    np.testing.assert_allclose(read_trc(path).in_metres(), 1.5)


@pytest.mark.parametrize('kwargs, match', [
    (dict(positions=np.zeros((2, 3)), marker_names=['a', 'b']), 'shape'),
    (dict(positions=np.zeros((2, 2, 3)), marker_names=['a']), '1 marker names for 2'),
    (dict(positions=np.zeros((2, 2, 3)), marker_names=['a', 'a']), 'repeat'),
    (dict(positions=np.zeros((2, 1, 3)), marker_names=['a\tb']), 'tab'),
    (dict(positions=np.zeros((2, 1, 3)), marker_names=['a'], data_rate=0.0), 'data_rate'),
    (dict(positions=np.zeros((2, 1, 3)), marker_names=['a'], units='in'), 'units'),
])
def test_write_rejects_bad_input(tmp_path, kwargs, match):
    kwargs.setdefault('data_rate', 25.0)
    with pytest.raises(ValueError, match=match):
        write_trc(tmp_path / 'x.trc', **kwargs)


def test_read_names_file_and_line(tmp_path):
    path = tmp_path / 'bad.trc'
    write_trc(path, np.zeros((3, 2, 3)), ['a', 'b'], 25.0)
    lines = path.read_text().splitlines()
    lines[7] = lines[7].replace('0.000000', 'zero', 1)
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(ValueError, match=r'bad\.trc:8: a field is not a number'):
        read_trc(path)
    path.write_text('\n'.join(lines[:-1]) + '\n')
    with pytest.raises(ValueError, match='header says 3 frames, file has 2'):
        read_trc(path)
    path.write_text('hello\n')
    with pytest.raises(ValueError, match='not a TRC file'):
        read_trc(path)


def _trc_text(rows, header_extra='', name_line='Frame#\tTime\ta\t\t\tb'):
    """A hand-written TRC of two markers; ``rows`` are the data lines after the blank line."""
    lines = ['PathFileType\t4\t(X/Y/Z)\th.trc',
             'DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits',
             f'50\t50\t{len(rows)}\t2\tmm{header_extra}',
             name_line, '\t\tX1\tY1\tZ1\tX2\tY2\tZ2']
    return '\n'.join(lines + ([''] + rows if rows else [])) + '\n'


def test_written_times_and_a_slow_rate_are_kept(tmp_path):
    path = tmp_path / 't.trc'
    write_trc(path, np.zeros((3, 1, 3)), ['a'], data_rate=0.5, times=[0.25, 2.5, 4.75])
    data = read_trc(path)
    assert data.data_rate == 0.5
    np.testing.assert_allclose(data.times, [0.25, 2.5, 4.75])
    with pytest.raises(ValueError, match='times must have shape'):
        write_trc(path, np.zeros((3, 1, 3)), ['a'], data_rate=25.0, times=[0.0, 1.0])


def test_read_hand_written_files_at_the_limits(tmp_path):
    path = tmp_path / 'h.trc'
    # five lines and no frame at all: a valid, empty file
    path.write_text(_trc_text([]))
    data = read_trc(path)
    assert data.positions.shape == (0, 2, 3) and data.marker_names == ['a', 'b']
    # more header values than keys (a trailing field) is accepted
    path.write_text(_trc_text(['1\t0.0\t1\t2\t3\t4\t5\t6'], header_extra='\t50'))
    np.testing.assert_array_equal(read_trc(path).positions[0], [[1, 2, 3], [4, 5, 6]])
    # trailing empty fields are dropped; a row of only frame and time has every marker missing
    path.write_text(_trc_text(['1\t0.00\t1\t2\t3\t4\t5\t6\t\t\t', '2\t0.02']))
    data = read_trc(path)
    np.testing.assert_array_equal(data.positions[0], [[1, 2, 3], [4, 5, 6]])
    assert np.isnan(data.positions[1]).all() and data.frame_numbers.tolist() == [1, 2]
    np.testing.assert_allclose(data.in_metres()[0, 1], [0.004, 0.005, 0.006])


@pytest.mark.parametrize('rows, match', [
    (['1\t0.0\t1\t2\t3\t4\t5\t6\t7'], r'h\.trc:7: expected up to 8 fields, got 9'),
    (['1'], r'h\.trc:7: expected up to 8 fields, got 1'),
])
def test_read_rejects_rows_of_the_wrong_length(tmp_path, rows, match):
    path = tmp_path / 'h.trc'
    path.write_text(_trc_text(rows))
    with pytest.raises(ValueError, match=match):
        read_trc(path)


def test_read_rejects_a_file_without_the_trc_header(tmp_path):
    path = tmp_path / 'h.trc'
    path.write_text(_trc_text(['1\t0.0\t1\t2\t3\t4\t5\t6']).replace('PathFileType', 'Path', 1))
    with pytest.raises(ValueError, match=r'h\.trc:1: not a TRC file'):
        read_trc(path)
    path.write_text('PathFileType\t4\n' * 4)
    with pytest.raises(ValueError, match='not a TRC file'):
        read_trc(path)
