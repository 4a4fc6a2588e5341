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


def test_a_warning_is_one_line_without_the_library_source(tmp_path):
    # run as the program: a warning reads as the command's, not as a line of core
    code = ("import sys, warnings\n"
            "from sportsreg import cli\n"
            "cli._parser = lambda argv: (_ for _ in ()).throw(SystemExit(0))\n"
            "sys.argv = ['sportsreg', 'bench']\n"
            "try:\n"
            "    cli.main()\n"
            "except SystemExit:\n"
            "    pass\n"
            "warnings.warn('the person touches the image border')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path, timeout=60)
    assert res.stderr == "sportsreg: warning: the person touches the image border\n", res.stderr


def test_ctrl_c_ends_with_a_line_not_a_traceback(monkeypatch, capsys):
    from sportsreg import cli
    from sportsreg.commands import bench

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench, "run", interrupted)
    assert cli.main(["bench", "--list"]) == 130
    assert capsys.readouterr().err.strip() == "sportsreg bench: interrupted"
