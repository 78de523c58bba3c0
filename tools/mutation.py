#!/usr/bin/env python3
"""Mutation testing of the core algorithm modules (``make mutation``; not part of ``make test``).

Runs mutmut (``pip install -e '.[mutation]'``) with the modules and tests of
``[tool.mutmut]`` in pyproject.toml, then writes a per-module report to
``build/mutation/report.txt`` (and ``report.json``).

mutmut's operator set is cut down to one plausible bug per site so that a run fits in about
half an hour on two cores: numbers (n -> n + 1), True/False, arithmetic, comparison and boolean
operators, ``is``/``in``, ``not`` dropped, ``break``/``continue``, augmented assignments and
conditional expressions. Left out: string literals (error messages), dropping or nulling each
call argument and assignments to None (thousands of mutants that crash at once and measure
little).

numba: mutmut skips decorated functions, so it never mutates the ``@njit`` kernels
(``skeleton_ik/_kernels.py``, the per-voxel loops of ``fusion.py`` and ``em.py``); the kernels
it compiles from its copy ``mutants/`` are unmutated and cached in a fresh ``NUMBA_CACHE_DIR``
(``build/mutation/numba-cache``, emptied on every run). The kernels get a second pass of their
own (``kernels``): cosmic-ray's operators (the same kinds as above) on the lines of the
``@njit`` functions, a seeded sample of ``KERNEL_SAMPLE`` mutants per module (every one would
take hours: each recompiles its kernels), each applied by cosmic-ray to a copy of ``src/``
under ``build/mutation/kernel-tree`` and tested there with a ``NUMBA_CACHE_DIR`` of its own,
new and empty, so the mutated source is what numba compiles and runs, and with
``NUMBA_BOUNDSCHECK=1``, so that a mutant writing past an array raises instead of corrupting
memory unseen.

Usage: ``tools/mutation.py [run|kernels|report]`` (default: all three).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / 'build' / 'mutation'

STATUS = {1: 'killed', 3: 'killed', 0: 'survived', 5: 'no tests', 33: 'no tests',
          34: 'skipped', 36: 'timeout', -24: 'timeout', 24: 'timeout', 152: 'timeout',
          255: 'timeout', None: 'not checked'}
COLUMNS = ('killed', 'timeout', 'survived', 'no tests', 'other')


def restrict_operators() -> None:
    from mutmut.mutation import mutators

    keep = {mutators.operator_number, mutators.operator_name, mutators.operator_swap_op,
            mutators.operator_keywords, mutators.operator_remove_unary_ops,
            mutators.operator_augmented_assignment, mutators.operator_if_exp}
    # in place: file_mutation holds a reference to this list
    mutators.mutation_operators[:] = [(t, op) for t, op in mutators.mutation_operators
                                      if op in keep]


#: Kernel modules, their narrowest tests, and how many of their kernel mutants to sample.
KERNEL_TESTS = {
    'src/occ_fusion/fusion.py': ['tests/test_fusion_model.py'],
    'src/blob_tracker/em.py': ['tests/test_tracker_em.py'],
    'src/skeleton_ik/_kernels.py': ['tests/test_skeleton_ccd.py', 'tests/test_skeleton_fk.py'],
}
KERNEL_SAMPLE = int(os.environ.get('MUTATION_KERNEL_SAMPLE', '20'))
KERNEL_SEED = 15
#: cosmic-ray operators of the kinds kept for mutmut (one plausible bug per site)
KERNEL_OPERATORS = (
    'ReplaceBinaryOperator_Add_Sub', 'ReplaceBinaryOperator_Sub_Add',
    'ReplaceBinaryOperator_Mul_Div', 'ReplaceBinaryOperator_Div_Mul',
    'ReplaceBinaryOperator_Pow_Mul', 'ReplaceComparisonOperator_Lt_LtE',
    'ReplaceComparisonOperator_LtE_Lt', 'ReplaceComparisonOperator_Gt_GtE',
    'ReplaceComparisonOperator_GtE_Gt', 'ReplaceComparisonOperator_Eq_NotEq',
    'ReplaceComparisonOperator_NotEq_Eq', 'ReplaceUnaryOperator_Delete_Not',
    'ReplaceTrueWithFalse', 'ReplaceFalseWithTrue', 'ReplaceAndWithOr', 'ReplaceOrWithAnd',
    'ReplaceBreakWithContinue', 'ReplaceContinueWithBreak', 'NumberReplacer',
)


def _njit_lines(path: Path) -> set[int]:
    """Line numbers of the bodies of the ``@njit`` functions of a module."""
    import ast

    lines = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef) and any(
                'njit' in ast.unparse(d) for d in node.decorator_list):
            lines.update(range(node.body[0].lineno, node.end_lineno + 1))
    return lines


def kernels() -> int:
    """A seeded sample of mutants of the ``@njit`` kernels, each tested with fresh caches."""
    import random
    import tempfile

    from cosmic_ray.commands.init import _all_work_items
    from cosmic_ray.mutating import mutate_and_test

    os.chdir(ROOT)
    tree = BUILD / 'kernel-tree'
    shutil.rmtree(tree, ignore_errors=True)
    shutil.copytree(ROOT / 'src', tree / 'src', ignore=shutil.ignore_patterns('__pycache__'))
    results = {}
    for module, tests in KERNEL_TESTS.items():
        path = tree / module
        lines = _njit_lines(path)
        specs = [m for item in _all_work_items([path], {}) for m in item.mutations
                 if m.operator_name.split('/')[-1] in KERNEL_OPERATORS
                 and m.start_pos[0] in lines]
        sample = random.Random(KERNEL_SEED).sample(specs, min(KERNEL_SAMPLE, len(specs)))
        rows = []
        for i, spec in enumerate(sorted(sample, key=lambda m: m.start_pos)):
            with tempfile.TemporaryDirectory(prefix='numba-', dir=BUILD) as cache:
                os.environ['NUMBA_CACHE_DIR'] = cache
                os.environ['PYTHONPATH'] = str(tree / 'src')
                # numba checks no bounds by default: a mutant that writes past an array (a
                # scratch array made smaller, a loop over 4 of 3 axes) would corrupt memory
                # silently; with bounds checks it raises IndexError and fails the tests
                os.environ['NUMBA_BOUNDSCHECK'] = '1'
                command = (f'{sys.executable} -m pytest -x -q -p no:cacheprovider '
                           + ' '.join(tests))
                result = mutate_and_test([spec], command, 600)
            outcome = result.test_outcome.value if result.test_outcome else result.worker_outcome
            diff = ''.join(result.diff or '')
            changed = [ln for ln in diff.splitlines() if ln.startswith(('-', '+'))
                       and not ln.startswith(('---', '+++'))]
            rows.append({'line': spec.start_pos[0], 'operator': spec.operator_name,
                         'occurrence': spec.occurrence, 'outcome': str(outcome),
                         'diff': changed})
            print(f'{module} {i + 1}/{len(sample)} line {spec.start_pos[0]} '
                  f'{spec.operator_name}: {outcome}', flush=True)
        results[module] = {'kernel_mutants': len(specs), 'sampled': rows}
    os.environ.pop('PYTHONPATH', None)
    os.environ.pop('NUMBA_BOUNDSCHECK', None)
    BUILD.mkdir(parents=True, exist_ok=True)
    (BUILD / 'kernels.json').write_text(json.dumps(results, indent=1) + '\n')
    return 0


def run() -> int:
    os.chdir(ROOT)
    shutil.rmtree(ROOT / 'mutants', ignore_errors=True)
    cache = BUILD / 'numba-cache'
    shutil.rmtree(cache, ignore_errors=True)
    cache.mkdir(parents=True)
    os.environ['NUMBA_CACHE_DIR'] = str(cache)
    # a mutant that sizes a kernel's array too small (or indexes past it) raises IndexError
    # instead of writing past the array: a clean failure, not a segfault of the test process
    # (which mutmut reports as "other", not killed)
    os.environ['NUMBA_BOUNDSCHECK'] = '1'
    restrict_operators()
    from mutmut.__main__ import cli

    try:
        cli(['run', '--max-children', os.environ.get('MUTATION_JOBS', '2')], standalone_mode=False)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def module_table() -> dict:
    """Per module: counts by status, and the surviving mutants' names."""
    table = {}
    for meta in sorted((ROOT / 'mutants' / 'src').rglob('*.py.meta')):
        rel = meta.relative_to(ROOT / 'mutants').as_posix()[:-len('.meta')]
        data = json.loads(meta.read_text())
        codes = data.get('exit_code_by_key', {})
        counts = Counter(STATUS.get(c, 'other') for c in codes.values())
        table[rel] = {
            'mutants': len(codes), **{k: counts.get(k, 0) for k in COLUMNS},
            'not_checked': counts.get('not checked', 0),
            'survivors': sorted(k for k, c in codes.items() if STATUS.get(c) == 'survived'),
            'untested': sorted(k for k, c in codes.items() if STATUS.get(c) == 'no tests'),
        }
    return table


def score(row: dict) -> float:
    done = row['mutants'] - row['not_checked']
    return (row['killed'] + row['timeout']) / done if done else float('nan')


def report() -> int:
    table = module_table()
    if not table:
        print('no mutmut results under mutants/: run `make mutation` first', file=sys.stderr)
        return 1
    lines = [f'{"module":<36}{"mutants":>8}{"killed":>8}{"timeout":>8}{"survived":>9}'
             f'{"no tests":>9}{"other":>6}{"score":>7}']
    total = Counter()
    for mod, row in table.items():
        lines.append(f'{mod:<36}{row["mutants"]:>8}{row["killed"]:>8}{row["timeout"]:>8}'
                     f'{row["survived"]:>9}{row["no tests"]:>9}{row["other"]:>6}'
                     f'{score(row):>7.1%}')
        total.update({k: row[k] for k in ('mutants', 'not_checked', *COLUMNS)})
    lines.append(f'{"all":<36}{total["mutants"]:>8}{total["killed"]:>8}{total["timeout"]:>8}'
                 f'{total["survived"]:>9}{total["no tests"]:>9}{total["other"]:>6}'
                 f'{score(total):>7.1%}')
    lines.append('score = (killed + timeout) / mutants; "no tests": no selected test calls the '
                 'function; "other": suspicious or crashed; both counted as not killed')
    for row in table.values():
        for name in row['survivors']:
            lines.append(f'survived  {name}')
        for name in row['untested']:
            lines.append(f'no tests  {name}')
    kernel_file = BUILD / 'kernels.json'
    if kernel_file.exists():
        lines.append('')
        lines.append('@njit kernels (cosmic-ray, seeded sample, fresh NUMBA_CACHE_DIR each):')
        for mod, res in json.loads(kernel_file.read_text()).items():
            c = Counter(r['outcome'] for r in res['sampled'])
            n = len(res['sampled'])
            lines.append(f'{mod:<36}{res["kernel_mutants"]:>8} kernel mutants, {n} sampled: '
                         f'{c.get("killed", 0)} killed, {c.get("survived", 0)} survived, '
                         f'{n - c.get("killed", 0) - c.get("survived", 0)} other')
        for mod, res in json.loads(kernel_file.read_text()).items():
            for r in res['sampled']:
                if r['outcome'] != 'killed':
                    lines.append(f'{r["outcome"]:<9} {mod}:{r["line"]} {r["operator"]} '
                                 f'{" | ".join(r["diff"])}')
    BUILD.mkdir(parents=True, exist_ok=True)
    (BUILD / 'report.txt').write_text('\n'.join(lines) + '\n')
    (BUILD / 'report.json').write_text(json.dumps(table, indent=1) + '\n')
    print('\n'.join(line for line in lines if not line.startswith(('survived ', 'no tests '))))
    print(f'full list of survivors: {BUILD / "report.txt"}')
    return 0


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    steps = args or ['run', 'kernels', 'report']
    if not set(steps) <= {'run', 'kernels', 'report'}:
        print(__doc__, file=sys.stderr)
        return 2
    rc = 0
    for step in steps:
        rc = {'run': run, 'kernels': kernels, 'report': report}[step]() or rc
    return rc


if __name__ == '__main__':
    sys.exit(main())
