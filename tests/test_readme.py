"""The README's shell blocks run as written in a fresh shell from the repository root.

Decision: the README's ```bash blocks are its commands (output and synopses are untagged).
Running them all is not possible in a test (the quick start runs the whole suite, the
node-by-node block starts nodes that run until Ctrl-C), so each command is checked where it
can go wrong in a fresh shell:

* its first word resolves there: a file of the repository, a shell builtin, or a program on
  the PATH of a login-less shell (``env -i``, no ROS sourced, no venv);
* every command substitution ``$(...)`` in it runs there and succeeds (the old
  ``$(python3 -c ...get_package_share_directory...)`` failed: no ``AMENT_PREFIX_PATH``, and the
  system python3 has no ament_index_python);
* a variable it uses was set by an earlier line of the same block;
* a file argument (``config/...``, ``$VAR`` set to a path) exists.
"""

import os
import re
import shlex
import subprocess

from k4_testing import ROOT

FRESH_ENV = {'PATH': '/usr/local/bin:/usr/bin:/bin', 'HOME': os.environ.get('HOME', '/root'),
             'LANG': 'C.UTF-8'}


def bash_blocks(path=os.path.join(ROOT, 'README.md')):
    """Yield (first line number, [command lines]) of every ```bash block."""
    lines = open(path).read().splitlines()
    k = 0
    while k < len(lines):
        if lines[k].strip() == '```bash':
            start, body = k + 2, []
            k += 1
            while lines[k].strip() != '```':
                body.append(lines[k])
                k += 1
            joined = '\n'.join(body).replace('\\\n', ' ')
            yield start, [ln for ln in joined.splitlines()
                          if ln.strip() and not ln.strip().startswith('#')]
        k += 1


def substitutions(code: str) -> list[str]:
    """Return the command substitutions ``$(...)`` of a line (balanced parentheses)."""
    out, k = [], code.find('$(')
    while k >= 0:
        depth, j = 0, k + 1
        while j < len(code):
            depth += {'(': 1, ')': -1}.get(code[j], 0)
            if depth == 0:
                break
            j += 1
        out.append(code[k + 2:j])
        k = code.find('$(', j)
    return out


def fresh(command: str) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', '--noprofile', '--norc', '-c', command], cwd=ROOT,
                          env=FRESH_ENV, capture_output=True, text=True, timeout=120)


def test_the_readme_has_shell_blocks():
    blocks = list(bash_blocks())
    assert len(blocks) >= 2
    assert any('./run_formation.sh' in ' '.join(b) for _, b in blocks)


def test_every_readme_command_resolves_in_a_fresh_shell():
    for start, block in bash_blocks():
        variables = {}
        for line in block:
            where = f'README.md block at line {start}: {line!r}'
            code = line.split(' #', 1)[0].strip()
            subs = substitutions(code)
            for sub in subs:
                r = fresh(sub)
                assert r.returncode == 0, f'{where}: $({sub}) fails in a fresh shell: {r.stderr}'
            plain = code
            for sub in subs:
                plain = plain.replace(f'$({sub})', 'X')
            for used in re.findall(r'\$\{?([A-Za-z_][A-Za-z0-9_]*)', plain):
                assert used in variables or used in ('PWD', 'HOME'), \
                    f'{where}: ${used} is not set by the block'
            words = shlex.split(plain)
            if words[0] == 'export':
                for w in words[1:]:
                    variables[w.split('=', 1)[0]] = w.split('=', 1)[1] if '=' in w else ''
                continue
            if re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*=.*', words[0]) and len(words) == 1:
                name, value = code.split('=', 1)
                variables[name] = value
                r = fresh(f'{code}; case "${name}" in */*) test -e "${name}" ;; esac')
                assert r.returncode == 0, f'{where}: ${name} is not a file here: {r.stderr}'
                continue
            first = words[0]
            if '/' in first:
                assert os.access(os.path.join(ROOT, first), os.X_OK), f'{where}: no {first}'
            else:
                r = fresh(f'command -v {shlex.quote(first)}')
                assert r.returncode == 0, f'{where}: {first} not found in a fresh shell'
            for w in words[1:]:
                if w.startswith(('config/', 'docs/', 'scripts/')):
                    assert os.path.exists(os.path.join(ROOT, w)), f'{where}: no file {w}'


def test_the_readme_reads_in_five_minutes():
    """At most 12,000 characters; the detail lives in docs/ (the map links it)."""
    text = open(os.path.join(ROOT, 'README.md'), encoding='utf-8').read()
    assert len(text) <= 12_000, len(text)
    for folder, _, files in os.walk(os.path.join(ROOT, 'docs')):
        for doc in files:
            rel = os.path.relpath(os.path.join(folder, doc), ROOT)
            if doc.endswith('.md'):
                assert f']({rel})' in text, f'{rel} is not in the documentation map'


DOCS = os.path.join(ROOT, 'docs')


def _pages():
    """Every markdown page of docs/, its subfolders included, and README.md."""
    out = [os.path.join(ROOT, 'README.md')]
    for folder, _, files in os.walk(DOCS):
        out += [os.path.join(folder, f) for f in sorted(files) if f.endswith('.md')]
    return out


def _slugs(path):
    """The anchors GitHub gives a page's headings (a repeated heading gets -1, -2, ...)."""
    seen, out = {}, set()
    in_code = False
    for line in open(path, encoding='utf-8'):
        if line.startswith('```'):
            in_code = not in_code
        if in_code or not re.match(r'#{1,6} ', line):
            continue
        slug = re.sub(r'[^\w\- ]', '', line.lstrip('#').strip().lower()).replace(' ', '-')
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f'{slug}-{n}')
    return out


def test_doc_pages_stay_within_their_sizes():
    """A reference page (docs/*.md) or an evidence page at most 25,000 characters; the
    reference pages together at most 150,000."""
    sizes = {p: len(open(p, encoding='utf-8').read()) for p in _pages()[1:]}
    big = {os.path.relpath(p, ROOT): n for p, n in sizes.items() if n > 25_000}
    assert not big, big
    reference = sum(n for p, n in sizes.items() if os.path.dirname(p) == DOCS)
    assert reference <= 150_000, reference


def test_every_reference_page_opens_with_the_questions_it_answers():
    """After its title each docs/*.md page (and each evidence index) opens with a 3-5 line
    quote: the questions it answers."""
    pages = [p for p in _pages()[1:] if os.path.dirname(p) == DOCS
             or os.path.basename(p) == 'README.md']
    assert len(pages) >= 12
    for p in pages:
        lines = open(p, encoding='utf-8').read().split('\n')
        assert lines[0].startswith('# ') and lines[1] == '', p
        quote = []
        for line in lines[2:]:
            if not line.startswith('> '):
                break
            quote.append(line)
        assert 3 <= len(quote) <= 5 and '?' in ' '.join(quote), (p, quote)


def test_every_relative_link_in_the_readme_and_docs_resolves():
    """Files and anchors alike: a moved section breaks the test, not the reader."""
    broken = []
    for p in _pages():
        text = re.sub(r'```.*?```', '', open(p, encoding='utf-8').read(), flags=re.S)
        for target in re.findall(r'\]\(([^)\s]+)\)', text):
            if re.match(r'[a-z]+:', target):
                continue
            path, _, anchor = target.partition('#')
            dest = os.path.normpath(os.path.join(os.path.dirname(p), path)) if path else p
            if not os.path.exists(dest):
                broken.append(f'{os.path.relpath(p, ROOT)}: {target} (no such file)')
            elif anchor and dest.endswith('.md') and anchor not in _slugs(dest):
                broken.append(f'{os.path.relpath(p, ROOT)}: {target} (no such heading)')
    assert not broken, '\n'.join(broken)


def test_no_doc_readme_or_source_file_refers_to_an_issue():
    """A decision is stated with its reason, not with the ticket that asked for it."""
    word = 'iss' + 'ue'                       # spelled apart: this file is checked too
    pattern = re.compile(rf'\b{word}s?\s*#?\d+|\bthe {word}\b|\b{word} asked|\b{word}\'s',
                         re.I)
    roots = ['README.md', 'docs', 'src', 'tests', 'bench', 'scripts', 'config', '.ci',
             'run_formation.sh', 'run_tests.sh', 'ros2run.sh', 'conftest.py', 'pytest.ini']
    found = []
    for r in roots:
        top = os.path.join(ROOT, r)
        files = [top] if os.path.isfile(top) else [
            os.path.join(f, n) for f, _, names in os.walk(top) for n in names]
        for path in files:
            if not path.endswith(('.md', '.py', '.sh', '.yaml', '.ini', '.txt', '.cfg',
                                  '.xml')) and os.path.basename(path) != 'run':
                continue
            if '__pycache__' in path:
                continue
            for k, line in enumerate(open(path, encoding='utf-8', errors='replace'), 1):
                if pattern.search(line):
                    found.append(f'{os.path.relpath(path, ROOT)}:{k}: {line.strip()[:80]}')
    assert not found, '\n'.join(found)
