"""The packages import one way only: tools -> algorithms (+ nodes) -> kinematics -> contract.

Every ``import`` and ``from ... import`` of every module under ``src/`` (top level or inside a
function) is read with :mod:`ast`, so a lazy import cannot hide an upward dependency.
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'

#: What each package may import from the project (itself always).
ALLOWED = {
    'occ_msgs_py': set(),
    'skeleton_ik': {'occ_msgs_py'},
    'occ_fusion': {'occ_msgs_py'},
    'blob_tracker': {'occ_msgs_py', 'skeleton_ik'},
    'occ_tools': {'occ_msgs_py', 'skeleton_ik', 'occ_fusion', 'blob_tracker'},
}
#: Modules that must not import rclpy (the algorithm is kept apart from ROS).
PURE = ('occ_fusion/fusion.py', 'occ_fusion/background.py', 'occ_fusion/sync.py',
        'blob_tracker/tracker.py', 'blob_tracker/em.py', 'blob_tracker/goals.py',
        'blob_tracker/init.py', 'blob_tracker/silhouette.py', 'skeleton_ik/ccd.py',
        'skeleton_ik/fk.py')


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split('.')[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
    return names


def test_every_package_is_listed():
    packages = {p.parent.name for p in SRC.glob('*/__init__.py')}
    assert packages == set(ALLOWED)


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_imports_run_down_the_layers(package):
    project = set(ALLOWED)
    wrong = {}
    for path in sorted((SRC / package).rglob('*.py')):
        bad = (imported_packages(path) & project) - ALLOWED[package] - {package}
        if bad:
            wrong[str(path.relative_to(SRC))] = sorted(bad)
    assert not wrong, f'{package} imports from a layer above it: {wrong}'


@pytest.mark.parametrize('module', PURE)
def test_algorithm_modules_do_not_import_rclpy(module):
    assert 'rclpy' not in imported_packages(SRC / module)
