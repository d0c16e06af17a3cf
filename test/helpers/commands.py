"""
``preisach-ff`` commands for the tests: in this process, or several in one ROS-free child.

:func:`in_process` calls ``cli.main`` here (no interpreter start, no numba cache load):
for tests of what a command does, not of its entry point (``test_help.py``,
``test_analysis.py``'s reproduction and the ``ros_free`` child keep real processes).
:func:`ros_free` runs commands one after another in a child where rclpy and every
message package cannot be imported, one interpreter start for all.
Both return ``subprocess.CompletedProcess`` objects: exit status, stdout, stderr.
"""

import contextlib
import io
import json
import os
import subprocess
import sys

#: The commands of argv[2] (a JSON list of argument lists) with :func:`in_process`, rclpy
#: and message packages unimportable (argv[1]: the test directory); prints a JSON list of
#: [status, stdout, stderr], one per command.
ROS_FREE = '''
import json, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in ("rclpy", "rosidl_runtime_py") or top.endswith("_msgs") \\
                or top == "builtin_interfaces":
            raise ImportError("ROS blocked: " + name)
sys.meta_path.insert(0, Block())
sys.path.insert(0, sys.argv[1])
from helpers.commands import in_process
done = [in_process(*argv) for argv in json.loads(sys.argv[2])]
assert "rclpy" not in sys.modules
json.dump([[d.returncode, d.stdout, d.stderr] for d in done], sys.stdout)
'''
TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def captured(call, *args):
    """Return ``(status, stdout, stderr)`` of ``call(*args)``: its return or its exit code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = call(*args)
        except SystemExit as exit:
            status = exit.code
    return status, out.getvalue(), err.getvalue()


def in_process(*args):
    """Run ``preisach-ff <args>`` with ``cli.main`` in this process; return its outcome."""
    from preisach_ff.app import cli
    argv = [str(a) for a in args]
    return subprocess.CompletedProcess(argv, *captured(cli.main, argv))


def ros_free(*commands, cwd=None):
    """Run each ``preisach-ff`` command (a sequence of arguments) in one ROS-free child."""
    argvs = [[str(a) for a in command] for command in commands]
    proc = subprocess.run([sys.executable, '-c', ROS_FREE, TESTS, json.dumps(argvs)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return [subprocess.CompletedProcess(argv, status, out, err)
            for argv, (status, out, err) in zip(argvs, json.loads(proc.stdout))]
