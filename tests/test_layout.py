"""The layout: layers of the core, no import circle, one key table behind every key."""

import ast
import json
import os
import re

import pytest
from k4_formation_agent.core import LAYERS
from k4_formation_agent.core.keydocs import markdown_table
from k4_formation_agent.core.keys import KEYS
from k4_testing import ROOT

PACKAGES = {
    'k4_formation_msgs_py': os.path.join(ROOT, 'src', 'k4_formation_msgs_py',
                                         'k4_formation_msgs_py'),
    'k4_formation_agent': os.path.join(ROOT, 'src', 'k4_formation_agent', 'k4_formation_agent'),
    'k4_formation_sim': os.path.join(ROOT, 'src', 'k4_formation_sim', 'k4_formation_sim'),
}
#: Longest module of the core and the nodes, unless its docstring argues why it is one thing.
MAX_LINES = 450
SIZE_ARGUMENT = 'Why one module'


def _modules():
    """Yield (dotted name, path) of every module of the three packages."""
    for pkg, folder in PACKAGES.items():
        for dirpath, _, files in os.walk(folder):
            for f in sorted(files):
                if f.endswith('.py'):
                    rel = os.path.relpath(os.path.join(dirpath, f), folder)[:-3]
                    parts = [pkg] + [p for p in rel.split(os.sep) if p != '__init__']
                    yield '.'.join(parts), os.path.join(dirpath, f)


MODULES = dict(_modules())


def _imports(name, path):
    """Yield (imported project module, line, is_local, source line) for every import."""
    src = open(path).read()
    tree = ast.parse(src)
    lines = src.splitlines()
    is_pkg = path.endswith('__init__.py')
    base = name.split('.') if is_pkg else name.split('.')[:-1]
    local_nodes = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for inner in ast.walk(node):
                if isinstance(inner, (ast.Import, ast.ImportFrom)):
                    local_nodes.add(id(inner))
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                mod = '.'.join(base[:len(base) - node.level + 1] + ([node.module]
                                                                   if node.module else []))
            else:
                mod = node.module or ''
            targets = [mod] + [f'{mod}.{a.name}' for a in node.names]
        else:
            continue
        for t in targets:
            if t in MODULES:
                yield t, node.lineno, id(node) in local_nodes, lines[node.lineno - 1]
        if id(node) in local_nodes:
            yield None, node.lineno, True, lines[node.lineno - 1]


def _graph():
    return {name: {t for t, *_ in _imports(name, path) if t and t != name}
            for name, path in MODULES.items()}


def test_no_import_circle_anywhere_function_local_imports_included():
    graph = _graph()
    state, stack = {}, []

    def visit(n):
        state[n] = 'open'
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 'open':
                cycle = stack[stack.index(m):] + [m]
                pytest.fail('import circle: ' + ' -> '.join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 'done'

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_core_modules_import_only_from_lower_layers():
    layer_of = {m: i for i, layer in enumerate(LAYERS) for m in layer}
    core = {n.split('.')[2]: n for n in MODULES
            if n.startswith('k4_formation_agent.core.')}
    assert set(core) == set(layer_of), 'every core module sits in exactly one layer'
    assert sum(len(layer) for layer in LAYERS) == len(layer_of)
    for short, name in core.items():
        for t, line, _, _ in _imports(name, MODULES[name]):
            if t is None or not t.startswith('k4_formation_agent.core.'):
                continue
            dep = t.split('.')[2]
            assert layer_of[dep] < layer_of[short], (
                f'{short} (layer {layer_of[short]}) imports {dep} (layer {layer_of[dep]}) '
                f'at line {line}')


def test_function_local_imports_say_they_are_for_start_up():
    for name, path in MODULES.items():
        lines = open(path).read().splitlines()
        for t, line, local, text in _imports(name, path):
            if not local:
                continue
            said = 'start-up' in text or 'start-up' in lines[line - 2]
            assert said, f'{path}:{line}: a function-local import without a start-up reason'


def test_the_core_imports_no_ros_and_the_packages_keep_their_direction():
    ros = re.compile(r'^\s*(from|import)\s+(rclpy|rcl_interfaces|geometry_msgs|std_msgs|'
                     r'k4_formation_msgs_py|k4_formation_sim)\b', re.M)
    for name, path in MODULES.items():
        src = open(path).read()
        if name.startswith('k4_formation_agent.core'):
            assert not ros.search(src), f'{name} imports ROS'
        deps = {t for t, *_ in _imports(name, path) if t}
        if name.startswith('k4_formation_agent'):
            assert not any(d.startswith('k4_formation_sim') for d in deps), name
        if name.startswith('k4_formation_msgs_py'):
            assert all(d.startswith('k4_formation_msgs_py') for d in deps), name


def test_only_the_simulator_package_imports_mujoco():
    physics = re.compile(r'^\s*(from|import)\s+mujoco\b', re.M)
    users = {name for name, path in MODULES.items() if physics.search(open(path).read())}
    assert users and all(name.startswith('k4_formation_sim') for name in users), users


def test_modules_of_the_core_and_the_nodes_stay_short_or_say_why():
    for name, path in MODULES.items():
        if name.startswith('k4_formation_msgs_py'):
            continue
        src = open(path).read()
        n = src.count('\n')
        doc = ast.get_docstring(ast.parse(src)) or ''
        assert n <= MAX_LINES or SIZE_ARGUMENT in doc, f'{name}: {n} lines'


# --- the key table -----------------------------------------------------------------------------

NAMES = {k.name for k in KEYS}


def _literal_calls(func_names, position):
    """Yield (path, line, string) for calls f(...) with a string literal argument there."""
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(open(path).read())):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            fname = f.id if isinstance(f, ast.Name) else (f.attr if isinstance(f, ast.Attribute)
                                                         else None)
            if fname in func_names and len(node.args) > position:
                arg = node.args[position]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    yield path, node.lineno, arg.value


def test_every_key_read_or_declared_is_in_the_key_table():
    seen = 0
    for path, line, value in _literal_calls({'read', 'declare', 'live_value'}, 1):
        if 'core/rosyaml' in path:
            continue
        seen += 1
        assert value in NAMES, f'{path}:{line}: key {value!r} is not in the key table'
    for path, line, value in _literal_calls({'key'}, 0):
        seen += 1
        assert value in NAMES, f'{path}:{line}: key {value!r} is not in the key table'
    assert seen > 40          # the scan found the readers
    # parameters are declared only by params.py, from the table
    for name, path in MODULES.items():
        if 'declare_parameter(' in open(path).read():
            assert name == 'k4_formation_agent.params', name


def test_the_docs_key_table_is_the_generated_one():
    with open(os.path.join(ROOT, 'docs', 'configuration.md')) as fh:
        text = fh.read()
    assert markdown_table() in text, (
        'docs/configuration.md disagrees with the key table: run '
        'python3 -m k4_formation_agent.core.keydocs docs/configuration.md')
    documented = set(re.findall(r'^\| `([a-z_]+)` \|', text, re.M))
    assert documented == NAMES


def test_every_key_the_readme_names_in_its_tables_is_in_the_key_table():
    with open(os.path.join(ROOT, 'README.md')) as fh:
        rows = [ln for ln in fh if ln.startswith('| `')]
    named = {n for row in rows for n in re.findall(r'`([a-z_]+)`', row.split('|')[1])}
    keys = named - {'agent', 'check_config', 'pose_bridge', 'simulator', 'centralized',
                    'analyze', 'basin_study', 'plot_run', 'recorder'}
    assert keys and keys <= NAMES, keys - NAMES


def test_the_suite_runs_realtime_tests_in_one_lane_first_then_slow_ones_and_spawns(tmp_path):
    """conftest.py: the tests marked realtime come first, in one xdist group, then those marked
    slow; multiprocessing never forks."""
    import multiprocessing
    import subprocess
    import sys
    assert multiprocessing.get_start_method() == 'spawn'
    (tmp_path / 'k4_order.py').write_text(
        'import json, os\n'
        'def pytest_collection_finish(session):\n'
        '    rows = [[i.nodeid, i.get_closest_marker("realtime") is not None,\n'
        '             i.get_closest_marker("slow") is not None,\n'
        '             [m.args for m in i.iter_markers("xdist_group")]] for i in session.items]\n'
        '    open(os.environ["K4_ORDER_OUT"], "w").write(json.dumps(rows))\n')
    out = tmp_path / 'order.json'
    env = {**os.environ, 'PYTHONPATH': f'{tmp_path}:{os.environ.get("PYTHONPATH", "")}',
           'K4_ORDER_OUT': str(out)}
    r = subprocess.run([sys.executable, '-m', 'pytest', '--co', '-q', '-p', 'no:xdist',
                        '-p', 'no:cacheprovider', '-p', 'k4_order'], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and out.exists(), r.stdout[-2000:] + r.stderr[-2000:]
    rows = json.loads(out.read_text())
    realtime = [row for row in rows if row[1]]
    slow = [row for row in rows if row[2] and not row[1]]
    assert len(realtime) > 15 and len(slow) > 10 and len(rows) > 500
    assert rows[:len(realtime)] == realtime                      # realtime first ...
    assert rows[len(realtime):len(realtime) + len(slow)] == slow    # ... then slow
    assert all(row[3] == [['realtime']] for row in realtime)      # one lane
    assert not any(row[3] for row in rows[len(realtime):])


def test_the_realtime_tests_really_share_one_worker(tmp_path):
    """In a real xdist session with the suite's conftest, two tests marked realtime run on one
    worker while the unmarked ones spread (pytest-xdist 3.8 under pytest 9 set a node id that
    pytest 9 no longer reads, and grouped nothing)."""
    import shutil
    import subprocess
    import sys
    shutil.copy(os.path.join(ROOT, 'conftest.py'), tmp_path / 'conftest.py')
    (tmp_path / 'pytest.ini').write_text('[pytest]\nmarkers =\n    realtime: x\n    slow: x\n')
    (tmp_path / 'test_lanes.py').write_text(
        'import os, time\nimport pytest\n'
        'def _note(name):\n'
        '    open(os.path.join(os.environ["K4_LANES"], name), "w").write(\n'
        '        os.environ.get("PYTEST_XDIST_WORKER", "none"))\n'
        '    time.sleep(0.3)\n'
        + ''.join(f'@pytest.mark.realtime\ndef test_rt{k}():\n    _note("rt{k}")\n'
                  for k in range(3))
        + ''.join(f'def test_other{k}():\n    _note("other{k}")\n' for k in range(6)))
    out = tmp_path / 'out'
    out.mkdir()
    r = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-n',
                        '2', '--dist', 'loadgroup', str(tmp_path)], cwd=tmp_path,
                       env={**os.environ, 'K4_LANES': str(out)}, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    ran = {p.name: p.read_text() for p in out.iterdir()}
    assert len(ran) == 9
    assert len({ran[f'rt{k}'] for k in range(3)}) == 1            # one lane
    assert len(set(ran.values())) == 2                             # and both workers worked


@pytest.mark.parametrize('pkg', ['k4_formation_agent', 'k4_formation_sim'])
def test_the_packages_start_numpy_with_one_blas_thread_unless_told(pkg):
    """Importing a package before numpy: OpenBLAS starts no thread pool (0.13 s of CPU a
    process); an OPENBLAS_NUM_THREADS the caller set is kept."""
    import subprocess
    import sys
    code = (f'import {pkg}, numpy, os; '
            'print(os.environ["OPENBLAS_NUM_THREADS"], len(os.listdir("/proc/self/task")))')
    env = {k: v for k, v in os.environ.items() if k != 'OPENBLAS_NUM_THREADS'}
    for preset, want in ((None, '1 1'), ('2', '2 2')):
        run_env = env if preset is None else {**env, 'OPENBLAS_NUM_THREADS': preset}
        out = subprocess.run([sys.executable, '-c', code], env=run_env, capture_output=True,
                             text=True, timeout=60, check=True).stdout.split()
        assert ' '.join(out) == want
