"""The command line under a pipe whose reader stops early (sportsreg bench --list | head)."""

import subprocess
import sys


def test_a_closed_pipe_ends_quietly():
    p = subprocess.Popen([sys.executable, "-m", "sportsreg", "bench", "--list"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # closed before the command can have started writing (it takes a Python start-up):
    # every write meets a closed pipe, as after head has had its lines
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
