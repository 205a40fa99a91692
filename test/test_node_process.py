"""A node executable's exit (``nodes/_running.run_process``): the code main() returns,
the atexit handlers run (the synthesis workers end with them), the output flushed, and
no interpreter finalization (where rclpy 7.1.6 can abort a cleanly ended node)."""
from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

PROGRAM = '''
import atexit, sys
from piezo_force_control.nodes._running import run_process
atexit.register(lambda: print("atexit ran", flush=True))
def main():
    print("partial line without newline", end="")
    {body}
run_process(main)
print("never reached")
'''


@pytest.mark.parametrize('body, code', [('return 0', 0), ('return 2', 2),
                                        ('return None', 0), ('sys.exit(3)', 3),
                                        ('raise SystemExit("bad")', 1)])
def test_run_process_exits_with_the_code_after_the_atexit_handlers(body, code):
    done = subprocess.run([sys.executable, '-c', PROGRAM.format(body=body)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == code, done.stderr
    assert done.stdout == 'partial line without newlineatexit ran\n'


def test_the_console_scripts_run_through_run_process():
    """Every node executable of setup.py is one of nodes/executables.py."""
    import re
    from pathlib import Path

    from piezo_force_control.nodes import executables
    setup = (Path(__file__).resolve().parents[1] / 'setup.py').read_text()
    scripts = dict(re.findall(r"'([a-z_-]+) = (piezo_force_control[\w.]+:\w+)'", setup))
    nodes = {k: v for k, v in scripts.items() if k != 'piezo-force'}
    assert set(nodes) == set(executables.__all__)
    for name, target in nodes.items():
        assert target == f'piezo_force_control.nodes.executables:{name}'
