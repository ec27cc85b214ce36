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
    """Issue 29: at most 12,000 characters; the detail lives in docs/ (the map links it)."""
    text = open(os.path.join(ROOT, 'README.md'), encoding='utf-8').read()
    assert len(text) <= 12_000, len(text)
    for doc in sorted(os.listdir(os.path.join(ROOT, 'docs'))):
        if doc.endswith('.md'):
            assert f'](docs/{doc})' in text, f'docs/{doc} is not in the documentation map'
