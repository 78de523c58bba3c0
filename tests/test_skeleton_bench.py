"""occ_tools.bench.ik: the bench-ik command runs and reports its figures (no timing asserts)."""

import json
import subprocess
import sys
from pathlib import Path

from occ_tools.bench import ik as bench

ROOT = Path(__file__).resolve().parents[1]


def test_bench_ik_json(capsys):
    assert bench.main(['--json', '--trials', '12', '--seed', '3']) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ('success_rate', 'median_residual_mm', 'p95_residual_mm', 'median_iterations',
                'ms_per_solve', 'fk_matrix_us', 'fk_quaternion_us'):
        assert key in out, key
    assert 0.0 <= out['success_rate'] <= 1.0
    # 12 seeded trials (seed 3): 10 reach every goal within 1 mm (measured success 0.833, median
    # residual 0.97 mm, p95 17.5 mm). One fewer success is allowed (9/12), not two: a CCD step
    # that no longer converges fails most trials.
    assert out['success_rate'] >= 9 / 12, out
    assert out['p95_residual_mm'] < 25.0, out
    assert out['trials'] == 12 and out['eta'] == 0.3 and out['weighting'] == 'inverse_joints'
    assert 0.0 <= out['median_residual_mm'] <= out['p95_residual_mm']
    assert out['ms_per_solve'] > 0.0
    assert out['limit_violations'] == 0


def test_bench_ik_text_and_compare(capsys):
    assert bench.main(['--trials', '5', '--compare', '--eta', '0.5']) == 0
    text = capsys.readouterr().out
    assert 'success' in text and 'ms/solve' in text
    assert 'eta=1 ' in text and 'weighting=uniform' in text and 'eta=0.5' in text


def test_bench_ik_rejects_bad_settings(capsys):
    assert bench.main(['--trials', '5', '--eta', '0']) == 2
    assert 'eta must be in (0, 1]' in capsys.readouterr().err
    assert bench.main(['--trials', '0']) == 2


def test_skeleton_ik_is_lint_clean():
    paths = [str(ROOT / 'src' / 'skeleton_ik'), *map(str, ROOT.glob('tests/test_skeleton_*.py'))]
    proc = subprocess.run([sys.executable, '-m', 'ruff', 'check', *paths], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
