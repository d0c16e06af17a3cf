"""
The pages' shell commands run verbatim, as doctests run Python examples.

Every fenced ``sh`` (or ``bash``, ``console``, ``shell``) block of ``README.md``,
``config/README.md`` and ``docs/*.md`` carries a line above it that says where it runs::

    <!-- commands: source; writes: runs/demo/run.mcap -->
    <!-- commands: workspace; manual (ROS processes) -->

``source``: the source tree after ``make venv`` (``.venv/bin/preisach-ff``, the
``config/`` files), here a fresh copy of ``config/`` and ``scripts/`` with the
checkout's ``.venv`` and no ``build/``, as in a fresh clone.  ``workspace``: a sourced
colcon workspace, here a fresh directory with ``ros2`` on ``PATH`` standing in for
``ros2 pkg prefix preisach_ff`` (an install prefix whose ``share/preisach_ff`` holds
``config/`` and ``launch/``) and ``ros2 run preisach_ff <executable>`` (the venv's
executable of that name, as ament_python installs it); any other ``ros2`` verb fails
(such a block is ``manual``).  ``manual`` blocks (ROS processes, a GUI, minutes of
benchmarks) are only checked for their mark; the others run in order, each page in
one directory, with ``bash -e``; each must exit with 0 and leave the files its
``writes:`` names.  The heavy part is a few offline runs (marker ``slow``: in
``make test``, not in ``make test-fast``).
"""

import glob
import os
import re
import shutil
import stat
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(REPO, '.venv')
PAGES = sorted([os.path.join(REPO, 'README.md'), os.path.join(REPO, 'config', 'README.md')]
               + glob.glob(os.path.join(REPO, 'docs', '*.md')))
SHELLS = ('sh', 'bash', 'console', 'shell')
FENCE = re.compile(r'^```([\w{}-]*)[^\n]*\n(.*?)^```', re.S | re.M)
MARK = re.compile(r'<!--\s*commands:\s*((?:(?!-->).)*?)\s*-->\s*\n\Z', re.S)
CONTEXTS = ('source', 'workspace')
#: Indented (not fenced) lines that look like commands: they would escape the test.
LOOSE = re.compile(r'^(?: {4}|\t)(?:\$ )?(?:\.venv/bin/|preisach-ff |ros2 |make |colcon )',
                   re.M)

ROS2_STAND_IN = '''#!/bin/bash
# ros2 as a sourced workspace of preisach_ff answers the two verbs the pages run.
if [ "$1 $2" = "pkg prefix" ] && [ "$3" = preisach_ff ]; then
  echo "$PREISACH_FF_PREFIX"; exit 0
fi
if [ "$1 $2" = "run preisach_ff" ] && [ -n "$3" ]; then
  exe=$3; shift 3; exec "$PREISACH_FF_VENV/bin/$exe" "$@"
fi
echo "ros2 $*: not stood in by test_doc_commands (mark the block manual)" >&2
exit 97
'''


def blocks(path):
    """Yield ``(line, spec, body)`` of every shell block of a page (spec None: unmarked)."""
    text = open(path).read()
    for match in FENCE.finditer(text):
        if match.group(1) not in SHELLS:
            continue
        mark = MARK.search(text[:match.start()])
        line = text.count('\n', 0, match.start()) + 1
        yield line, (mark.group(1) if mark else None), match.group(2)


def parse(spec):
    """Return ``(context, manual, writes)`` of a mark's text."""
    parts = [p.strip() for p in spec.split(';')]
    context, manual, writes = parts[0], False, []
    for part in parts[1:]:
        if part.startswith('manual'):
            manual = True
        elif part.startswith('writes:'):
            writes = part[len('writes:'):].split()
        else:
            raise ValueError(f'unknown part {part!r} of the mark')
    if context not in CONTEXTS:
        raise ValueError(f'context {context!r} is not one of {CONTEXTS}')
    return context, manual, writes


def _name(path):
    return os.path.relpath(path, REPO)


def test_every_command_block_says_where_it_runs():
    """Each shell block is marked; no command hides in an indented block."""
    problems = []
    for path in PAGES:
        for line, spec, _ in blocks(path):
            if spec is None:
                problems.append(f'{_name(path)}:{line}: a shell block without '
                                '<!-- commands: source|workspace[; manual][; writes: ...] -->')
                continue
            try:
                parse(spec)
            except ValueError as err:
                problems.append(f'{_name(path)}:{line}: {err}')
        text = open(path).read()
        for match in LOOSE.finditer(text):
            line = text.count('\n', 0, match.start()) + 1
            problems.append(f'{_name(path)}:{line}: a command in an indented block: '
                            'put it in a marked ```sh block')
    assert not problems, '\n'.join(problems)


def test_the_marks_are_read():
    """The parser sees what the pages say (an oracle of its own: a page written here)."""
    assert parse('source; writes: a b') == ('source', False, ['a', 'b'])
    assert parse('workspace; manual (ROS processes)') == ('workspace', True, [])
    with pytest.raises(ValueError, match='context'):
        parse('elsewhere')
    readme = dict((line, spec) for line, spec, _ in blocks(os.path.join(REPO, 'README.md')))
    assert any(spec and spec.startswith('workspace') and 'manual' not in spec
               for spec in readme.values()), readme


def _context(kind, root):
    """Return ``(cwd, env)`` of a fresh directory of ``kind``."""
    from preisach_ff.app import processes
    env = processes.ros_environment(processes.pick_domain_id(), root / 'ros_home')
    if kind == 'source':
        cwd = root / 'clone'
        cwd.mkdir()
        shutil.copytree(os.path.join(REPO, 'config'), cwd / 'config')
        shutil.copytree(os.path.join(REPO, 'scripts'), cwd / 'scripts')
        os.symlink(VENV, cwd / '.venv')
        return cwd, env
    prefix = root / 'install' / 'preisach_ff'
    share = prefix / 'share' / 'preisach_ff'
    share.mkdir(parents=True)
    for name in ('config', 'launch'):
        shutil.copytree(os.path.join(REPO, name), share / name)
    bin_dir = root / 'bin'
    bin_dir.mkdir()
    ros2 = bin_dir / 'ros2'
    ros2.write_text(ROS2_STAND_IN)
    ros2.chmod(ros2.stat().st_mode | stat.S_IXUSR)
    cwd = root / 'user'
    cwd.mkdir()
    env.update(PATH=f'{bin_dir}{os.pathsep}{env.get("PATH", "")}',
               PREISACH_FF_PREFIX=str(prefix), PREISACH_FF_VENV=VENV)
    return cwd, env


RUNNABLE = [(path, line, spec, body) for path in PAGES for line, spec, body in blocks(path)
            if spec is not None and not parse(spec)[1]]


@pytest.mark.slow
@pytest.mark.parametrize('page', sorted({p for p, *_ in RUNNABLE}), ids=_name)
def test_the_commands_of_a_page_run_verbatim(page, tmp_path):
    if not os.path.exists(os.path.join(VENV, 'bin', 'preisach-ff')):
        pytest.fail(f'no {VENV}/bin/preisach-ff: run make venv')
    places = {}
    for path, line, spec, body in RUNNABLE:
        if path != page:
            continue
        kind, _, writes = parse(spec)
        if kind not in places:
            places[kind] = _context(kind, tmp_path / kind)
        cwd, env = places[kind]
        done = subprocess.run(['bash', '-e', '-o', 'pipefail', '-c', body], cwd=cwd, env=env,
                              capture_output=True, text=True, timeout=900)
        where = f'{_name(page)}:{line} ({kind})'
        assert done.returncode == 0, f'{where} exited {done.returncode}:\n{body}\n' \
            f'{done.stdout[-3000:]}\n{done.stderr[-3000:]}'
        assert 'Traceback' not in done.stderr, f'{where}:\n{done.stderr[-3000:]}'
        missing = [w for w in writes if not os.path.exists(cwd / w)]
        assert not missing, f'{where} did not write {missing}'


def test_a_missing_output_directory_is_made_or_refused_in_one_line(tmp_path):
    """Every command that writes takes a missing directory: made, or one line, no traceback."""
    config = os.path.join(REPO, 'config', 'demo.yaml')
    cli = [sys.executable, '-m', 'preisach_ff.app.cli']
    deep = tmp_path / 'a' / 'b'
    done = subprocess.run([*cli, 'simulate', config, '--out', str(deep / 'sim'), '--quiet',
                           '--figures', 'none', '--mesh', '20'],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and (deep / 'sim' / 'run.mcap').is_file(), done.stderr
    done = subprocess.run([*cli, 'analyze', str(deep / 'sim' / 'run.mcap'), '--out',
                           str(tmp_path / 'c' / 'd'), '--figures', 'none'],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and (tmp_path / 'c' / 'd' / 'metrics.json').is_file(), \
        done.stderr
    blocked = tmp_path / 'file'
    blocked.write_text('x')
    done = subprocess.run([*cli, 'simulate', config, '--out', str(blocked / 'sim'), '--quiet',
                           '--figures', 'none', '--mesh', '20'],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode != 0 and 'Traceback' not in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
