"""
Check that no measured figure left the docs: every number of the docs at REV is in them now.

    python3 scripts/docs_figures.py REV

A figure is a number token of a page (``1.0014``, ``99.64%``, ``3,360``, ``2.6e4``), taken
from README.md and every page under docs/ (subfolders included), outside code blocks, and
compared as text (thousands separators and a trailing % dropped).  Prints the figures of REV
found nowhere now, with the page and line they were on; exit 1 if there are any.  Integers
below 100 are left out (section numbers, counts of a few, list markers).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NUMBER = re.compile(r'(?<![\w.])-?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?%?(?![\w])')


def figures(text: str) -> dict[str, int]:
    """Return each figure of ``text`` with the first line it is on (code blocks left out)."""
    out: dict[str, int] = {}
    in_code = False
    for k, line in enumerate(text.split('\n'), 1):
        if line.startswith('```'):
            in_code = not in_code
            continue
        if in_code:
            continue
        for tok in NUMBER.findall(line):
            norm = tok.replace(',', '').rstrip('%')
            try:
                if '.' not in norm and 'e' not in norm and abs(int(norm)) < 100:
                    continue
            except ValueError:
                continue
            out.setdefault(norm, k)
    return out


def pages_at(rev: str) -> dict[str, str]:
    names = subprocess.run(['git', 'ls-tree', '-r', '--name-only', rev, '--', 'README.md',
                            'docs'], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    return {n: subprocess.run(['git', 'show', f'{rev}:{n}'], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout
            for n in names if n.endswith('.md')}


def pages_now() -> dict[str, str]:
    out = {'README.md': open(os.path.join(ROOT, 'README.md'), encoding='utf-8').read()}
    for folder, _, files in os.walk(os.path.join(ROOT, 'docs')):
        for f in files:
            if f.endswith('.md'):
                path = os.path.join(folder, f)
                out[os.path.relpath(path, ROOT)] = open(path, encoding='utf-8').read()
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print('usage: docs_figures.py REV', file=sys.stderr)
        return 2
    now: set[str] = set()
    for text in pages_now().values():
        now |= set(figures(text))
    lost = []
    for page, text in sorted(pages_at(argv[0]).items()):
        lost += [(page, line, fig) for fig, line in figures(text).items() if fig not in now]
    for page, line, fig in lost:
        print(f'{page}:{line}: {fig}')
    total = sum(len(figures(t)) for t in pages_at(argv[0]).values())
    print(f'{total} figures at {argv[0]}, {len(lost)} not in the docs now')
    return 1 if lost else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
