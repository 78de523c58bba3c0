"""occ-replay convert: synth -> convert -> read gives back identical pixels and shared stamps;
the real flat GrImage layout converts too; the converter refuses to overwrite without --force."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from occ_msgs_py import conversions as conv
from occ_msgs_py import topics
from occ_tools.bagio import bag_info, read_messages
from occ_tools.replay import START_NS, convert

VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope='module')
def small_sequence(tmp_path_factory):
    from occ_tools.synth.procedural_motion import write_walk_bvh

    root = tmp_path_factory.mktemp('seq')
    motion = write_walk_bvh(root / 'walk.bvh', seconds=2.0, fps=30.0)
    seq = root / 'seq'
    subprocess.run([str(VENV_BIN / 'occ-synth'), str(seq), '--motion', str(motion),
                    '--cameras', '3', '--frames', '3', '--width', '96', '--height', '72',
                    '--background-frames', '2', '--seed', '3'], check=True,
                   capture_output=True)
    return seq


def test_round_trip_pixels_and_stamps(small_sequence, tmp_path):
    from occ_tools.seq4d import open_sequence

    bag = tmp_path / 'bag'
    summary = convert(small_sequence, bag, quiet=True)
    assert summary['frames'] == 3 and summary['cameras'] == 3
    assert summary['background_frames'] == 2
    seq = open_sequence(small_sequence)
    period = int(round(1e9 / seq.fps))
    images, backgrounds, infos = {}, {}, {}
    for topic, t, msg in read_messages(bag):
        if msg.__class__.__name__ == 'Image':
            assert conv.stamp_to_ns(msg.header.stamp) == t
            target = backgrounds if '/background/' in topic else images
            target.setdefault(topic, []).append((t, conv.image_to_rgb(msg).copy()))
        else:
            infos.setdefault(topic, []).append(msg)
    for c in range(3):
        frames = images[topics.image_topic(c)]
        assert [t for t, _ in frames] == [START_NS + (2 + 1 + i) * period for i in range(3)]
        for i, (_, img) in enumerate(frames):
            np.testing.assert_array_equal(img, seq.read_image(c, i))
        bgs = backgrounds[topics.background_topic(c)]
        assert [t for t, _ in bgs] == [START_NS + j * period for j in range(2)]
        np.testing.assert_array_equal(bgs[1][1], seq.read_background(c, 1))
        # the calibration travels in the bag: one before the background, one per frame
        assert len(infos[topics.camera_info_topic(c)]) == 1 + 3
        model = conv.camera_info_to_model(infos[topics.camera_info_topic(c)][0])
        np.testing.assert_allclose(model.projection_matrix, seq.cameras[c].projection_matrix,
                                   rtol=1e-9, atol=1e-9)
    # synthetic sequences have background frames: no (true) silhouettes in the bag by default
    assert not any(t.name.endswith('/silhouette') for t in bag_info(bag).topics)


def test_cli_refuses_overwrite(small_sequence, tmp_path):
    bag = tmp_path / 'bag'
    cmd = [str(VENV_BIN / 'occ-replay'), 'convert', str(small_sequence), str(bag), '--quiet']
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 1 and '--force' in again.stderr
    assert subprocess.run(cmd + ['--force'], capture_output=True).returncode == 0
    info = subprocess.run([str(VENV_BIN / 'occ-replay'), 'info', str(bag)], capture_output=True,
                          text=True, check=True).stdout
    assert 'cameras:   3' in info and '/cam2/image_raw' in info


def test_every_compression_holds_the_same_messages(small_sequence, tmp_path):
    """none (the default), lz4 and zstd: the same messages, in chunks of that compression."""
    from mcap.reader import make_reader

    bags = {c: tmp_path / c for c in ('zstd', 'lz4', 'none', 'default')}
    for compression, bag in bags.items():
        subprocess.run([str(VENV_BIN / 'occ-replay'), 'convert', str(small_sequence), str(bag),
                        '--quiet'] + (['--compression', compression]
                                      if compression != 'default' else []),
                       check=True, capture_output=True)

    def content(bag):
        return [(topic, t, bytes(conv.image_to_rgb(msg)) if hasattr(msg, 'encoding') else None)
                for topic, t, msg in read_messages(bag)]

    assert content(bags['none']) == content(bags['zstd']) == content(bags['lz4'])

    def chunk_compressions(bag):
        with open(next(bag.glob('*.mcap')), 'rb') as f:
            return {c.compression for c in make_reader(f).get_summary().chunk_indexes}

    assert chunk_compressions(bags['zstd']) == {'zstd'}
    assert chunk_compressions(bags['lz4']) == {'lz4'}
    assert chunk_compressions(bags['none']) == {''}
    assert chunk_compressions(bags['default']) == {''}
    from occ_tools.bagio import AtomicBagWriter

    with pytest.raises(ValueError, match=r"compression must be one of \('zstd', 'lz4', 'none'\)"):
        AtomicBagWriter(tmp_path / 'x', compression='gzip')


def test_cli_names_a_bad_sequence(tmp_path):
    r = subprocess.run([str(VENV_BIN / 'occ-replay'), 'convert', str(tmp_path / 'nothing'),
                        str(tmp_path / 'bag')], capture_output=True, text=True)
    assert r.returncode == 2 and 'nothing' in r.stderr
    assert not (tmp_path / 'bag').exists()


def test_real_grimage_frame_converts_with_silhouettes(grimage_dir, tmp_path):
    bag = tmp_path / 'dancer'
    summary = convert(grimage_dir, bag, quiet=True)
    assert summary['cameras'] == 8 and summary['frames'] == 1 and summary['silhouettes']
    counts = {t.name: t.count for t in bag_info(bag).topics}
    for c in range(8):
        assert counts[topics.image_topic(c)] == 1
        assert counts[topics.silhouette_topic(c)] == 1
    silh = [conv.image_to_numpy(m) for _, _, m in read_messages(bag, [topics.silhouette_topic(0)])]
    assert set(np.unique(silh[0])) <= {0, 255} and (silh[0] == 255).mean() > 0.01
