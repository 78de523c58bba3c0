"""occ-synth command line: determinism for a seed, atomic output, refusal without --force."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from occ_tools.synth import cli
from occ_tools.synth import generate as generate_mod
from occ_tools.synth.render import Renderer


@pytest.fixture
def walk(motions_dir):
    return motions_dir / 'cmu_131_01.bvh'


def _args(out, motion, *extra):
    return [str(out), '--motion', str(motion), '--cameras', '3', '--frames', '2',
            '--width', '160', '--height', '120', '--background-frames', '2', *extra]


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob('*')) if p.is_file() and p.suffix == '.png'}


def test_deterministic_for_a_seed(tmp_path, walk, capsys):
    assert cli.main(_args(tmp_path / 'a', walk, '--seed', '7', '--preset', 'hard')) == 0
    assert cli.main(_args(tmp_path / 'b', walk, '--seed', '7', '--preset', 'hard')) == 0
    assert cli.main(_args(tmp_path / 'c', walk, '--seed', '8', '--preset', 'hard')) == 0
    a, b, c = (_digest(tmp_path / n) for n in 'abc')
    assert len(a) == 3 * (2 + 2 + 2)  # images, silhouettes, background frames per camera
    assert a == b
    silh = [k for k in a if 'Silhouettes' in k]
    imgs = [k for k in a if 'Silhouettes' not in k]
    # Another seed: other noise and textures, the same true silhouettes.
    assert all(a[k] == c[k] for k in silh)
    assert all(a[k] != c[k] for k in imgs)
    assert 'occ-synth: frame 2/2' in capsys.readouterr().err


def test_refuses_to_overwrite_without_force(tmp_path, walk, capsys):
    out = tmp_path / 'seq'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert cli.main(_args(out, walk)) == 2
    assert 'exists (use --force' in capsys.readouterr().err
    assert (out / 'keep.txt').read_text() == 'mine'
    assert cli.main(_args(out, walk, '--force')) == 0
    assert not (out / 'keep.txt').exists() and (out / 'sequence.yaml').is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['seq']


def test_interrupted_run_leaves_nothing(tmp_path, walk, monkeypatch):
    calls = []
    real = Renderer.render

    def failing(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Renderer, 'render', failing)
    with pytest.raises(KeyboardInterrupt):
        cli.main(_args(tmp_path / 'seq', walk))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('extra, match', [
    (['--cameras', '0'], '--cameras must be >= 1'),
    (['--fps', '-1'], '--fps must be positive'),
    (['--start-frame', '100000'], 'past the end'),
    (['--set', 'noise_level=loud'], 'expected a number'),
    (['--set', 'sparkle=1'], 'unknown option "sparkle"'),
    (['--set', 'shadow_level=2'], 'shadow_level must be in [0, 1]'),
])
def test_bad_arguments_are_reported(tmp_path, walk, capsys, extra, match):
    assert cli.main(_args(tmp_path / 'seq', walk, *extra)) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / 'seq').exists()


def test_bad_motion_file_is_reported(tmp_path, capsys):
    bad = tmp_path / 'bad.bvh'
    bad.write_text('HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n}\nMOTION\nFrames: 0\n')
    assert cli.main(_args(tmp_path / 'seq', bad)) == 2
    assert 'bad.bvh:' in capsys.readouterr().err


def test_noise_and_drift_switches(tmp_path, walk):
    """Without noise and drift the empty scene is identical frame to frame; with them, not."""
    from occ_tools.seq4d import open_sequence

    quiet = open_sequence(generate_mod.generate(
        tmp_path / 'q', generate_mod.SynthConfig(
            motion=walk, cameras=1, frames=1, width=96, height=72, background_frames=2,
            options=generate_mod.PRESETS['clean'].__class__(noise=False)),
        progress=lambda m: None))
    np.testing.assert_array_equal(quiet.read_background(0, 0), quiet.read_background(0, 1))
    noisy = open_sequence(generate_mod.generate(
        tmp_path / 'n', generate_mod.SynthConfig(
            motion=walk, cameras=1, frames=1, width=96, height=72, background_frames=2,
            preset='hard'), progress=lambda m: None))
    diff = noisy.read_background(0, 0).astype(float) - noisy.read_background(0, 1)
    # Hard noise: sigma up to 4 grey levels per frame, so the difference has sigma ~ 3-6.
    assert 2.0 < diff.std() < 8.0
