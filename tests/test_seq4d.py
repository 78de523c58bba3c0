"""seq4d.open_sequence on the three layouts, and its errors on bad or inconsistent sequences."""

import shutil

import cv2
import numpy as np
import pytest

from occ_tools.seq4d import image_size, open_sequence
from occ_tools.synth.generate import SynthConfig, generate

W, H = 128, 96


@pytest.fixture(scope='module')
def synth_root(tmp_path_factory):
    from conftest import SHARED_DATA

    motion = SHARED_DATA / 'motions' / 'cmu_05_16.bvh'
    if not motion.is_file():
        pytest.skip(f'real data {motion} is absent (see ../shared/data/README.md)')
    out = tmp_path_factory.mktemp('seq4d') / 'synth'
    generate(out, SynthConfig(motion=motion, cameras=3, frames=3, width=W, height=H,
                              background_frames=2, seed=2), progress=lambda m: None)
    return out


@pytest.fixture
def repo_root(synth_root, tmp_path):
    """The real 4D Repository layout: setup/ and <seq>/ only (no rig, no metadata)."""
    root = tmp_path / 'repo'
    root.mkdir()
    shutil.copytree(synth_root / 'setup', root / 'setup')
    shutil.copytree(synth_root / 'cmu_05_16', root / 'dance')
    return root


def test_flat_grimage_layout(grimage_dir):
    seq = open_sequence(grimage_dir)
    assert seq.layout == 'flat' and seq.name == '00023'
    assert seq.frame_numbers == [8550] and seq.fps is None
    assert [c.name for c in seq.cameras] == [f'cam{i}' for i in range(8)]
    assert seq.image_path(3, 0).name == 'cam03_00023_0000008550.png'
    assert seq.silhouette_path(3, 0).name == 'silh_cam03_00023_0000008550.pbm'
    img = seq.read_image(0, 0)
    assert img.shape == (582, 780, 3) and img.dtype == np.uint8
    # A red dress: the red channel dominates inside the silhouette (so the image is RGB).
    silh = seq.read_silhouette(0, 0)
    assert set(np.unique(silh)) == {0, 255}
    dress = img[silh == 255].astype(float).mean(axis=0)
    assert dress[0] > dress[2]
    assert seq.num_background_frames == 0 and seq.ground_truth_path is None
    with pytest.raises(IndexError):
        seq.read_background(0, 0)
    with pytest.raises(IndexError):
        seq.read_image(8, 0)


def test_occ_synth_layout(synth_root):
    seq = open_sequence(synth_root)
    assert seq.layout == 'occ-synth' and seq.name == 'cmu_05_16' and seq.fps == 25.0
    assert seq.frame_numbers == [0, 1, 2] and seq.num_background_frames == 2
    assert seq.rig_path == synth_root / 'rig.yaml'
    assert seq.ground_truth_path.name == 'ground_truth.trc'
    assert seq.body_path.name == 'ground_truth_body.npz'
    assert seq.read_background(2, 1).shape == (H, W, 3)
    assert seq.background_path(2, 1) == synth_root / 'Background' / 'cam-002' / 'img_000001.png'
    assert seq.read_silhouette(1, 2).dtype == np.uint8


def test_4d_repository_layout(synth_root, repo_root):
    seq = open_sequence(repo_root)
    ref = open_sequence(synth_root)
    assert seq.layout == '4drepository' and seq.name == 'dance' and seq.fps is None
    assert seq.num_background_frames == 0 and seq.body_path is None and seq.models_dir is None
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1.5, -1.5, 0.0], [1.5, 1.5, 2.0], size=(40, 3))
    for a, b in zip(seq.cameras, ref.cameras, strict=True):
        assert a.name == b.name and (a.width, a.height) == (W, H)
        np.testing.assert_allclose(a.project(pts)[0], b.project(pts)[0], atol=1e-6)
    np.testing.assert_array_equal(seq.read_image(2, 1), ref.read_image(2, 1))
    np.testing.assert_array_equal(seq.read_silhouette(0, 2), ref.read_silhouette(0, 2))
    # Without silhouettes the layout still opens; with Models/Off it reports the folder.
    shutil.rmtree(repo_root / 'dance' / 'SilhouettesPictures')
    (repo_root / 'dance' / 'Models' / 'Off').mkdir(parents=True)
    seq = open_sequence(repo_root)
    assert seq.silhouette_paths is None and seq.read_silhouette(0, 0) is None
    assert seq.models_dir == repo_root / 'dance' / 'Models' / 'Off'


def test_camera_missing_a_frame(repo_root):
    victim = repo_root / 'dance' / 'Pictures' / 'cam-001' / 'img_000002.png'
    victim.unlink()
    with pytest.raises(ValueError, match=r'cam-001.*img_000002\.png.*missing'):
        open_sequence(repo_root)


def test_missing_silhouette(repo_root):
    (repo_root / 'dance' / 'SilhouettesPictures' / 'cam-002' / 'silh_000000.png').unlink()
    with pytest.raises(ValueError, match=r'cam-002.*silh_000000\.png.*missing'):
        open_sequence(repo_root)


def test_differing_image_sizes(repo_root):
    victim = repo_root / 'dance' / 'Pictures' / 'cam-002' / 'img_000000.png'
    cv2.imwrite(str(victim), np.zeros((H + 2, W, 3), np.uint8))
    with pytest.raises(ValueError, match=r'cam-002.*img_000000\.png: image is 128x98'):
        open_sequence(repo_root)
    assert image_size(victim) == (W, H + 2)
    # A later frame of another size is caught when read.
    cv2.imwrite(str(victim), np.zeros((H, W, 3), np.uint8))
    later = repo_root / 'dance' / 'Pictures' / 'cam-000' / 'img_000002.png'
    cv2.imwrite(str(later), np.zeros((H, W + 4, 3), np.uint8))
    seq = open_sequence(repo_root)
    with pytest.raises(ValueError, match=r'img_000002\.png: image is 132x96, camera cam0'):
        seq.read_image(0, 2)


def test_bad_calibration(repo_root):
    txt = repo_root / 'setup' / 'cam01.txt'
    txt.write_text(' '.join(txt.read_text().split()[:11]))
    with pytest.raises(ValueError, match=r'cam01\.txt.*12 numbers, got 11'):
        open_sequence(repo_root)
    (repo_root / 'setup' / 'cam01.txt').unlink()
    with pytest.raises(ValueError, match=r'do not match the calibration files'):
        open_sequence(repo_root)


def test_flat_layout_missing_frame(grimage_dir, tmp_path):
    root = tmp_path / 'flat'
    root.mkdir()
    for p in grimage_dir.iterdir():
        if p.name.startswith(('cam00', 'cam01', 'silh_cam00', 'silh_cam01')):
            shutil.copy(p, root / p.name)
    assert open_sequence(root).num_cameras == 2
    shutil.copy(root / 'cam00_00023_0000008550.png', root / 'cam00_00023_0000008551.png')
    with pytest.raises(ValueError, match=r'cam01_00023_0000008551\.png: camera 1 lacks frame'):
        open_sequence(root)


def test_not_a_sequence(tmp_path):
    with pytest.raises(ValueError, match='not a sequence'):
        open_sequence(tmp_path)
    with pytest.raises(ValueError, match='not a directory'):
        open_sequence(tmp_path / 'nope')


def test_a_setup_txt_that_disagrees_with_rig_yaml_is_an_error(synth_root, tmp_path):
    """rig.yaml wins in an occ-synth sequence; a garbage or different setup/camNN.txt beside it
    was converted silently, so nobody knew which calibration a tool read."""
    import shutil

    other = '800 0 80 100  0 800 60 200  0 0 1 3'      # a valid camera, not rig.yaml's
    for text, message in (('garbage', 'cam00.txt'), (other, 'not camera')):
        root = tmp_path / f'seq_{len(text)}'
        shutil.copytree(synth_root, root)
        (sorted((root / 'setup').glob('cam*.txt'))[0]).write_text(text)
        with pytest.raises(ValueError, match=message):
            open_sequence(root)
    assert open_sequence(synth_root).num_cameras == 3
