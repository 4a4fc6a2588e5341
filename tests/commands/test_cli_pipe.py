"""The command line run as the program: under a pipe whose reader stops early
(sportsreg bench --list | head), its warnings, and what libraries print."""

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


def test_a_damaged_mp4_gets_the_commands_message_alone(tmp_path):
    # FFmpeg logs "moov atom not found" on stderr by itself, before the command's
    # own message, unless its log is quieted for the run
    import os

    import cv2
    import numpy as np
    whole = tmp_path / "whole.mp4"
    out = cv2.VideoWriter(str(whole), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
    for k in range(10):
        out.write(np.full((48, 64, 3), 20 * k, dtype=np.uint8))
    out.release()
    cut = tmp_path / "cut.mp4"
    data = whole.read_bytes()
    cut.write_bytes(data[:data.index(b"moov") - 4])       # the file up to its moov box
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_FFMPEG_LOGLEVEL"}
    ref = os.path.join(os.path.dirname(__file__), "..", "..", "data", "sample",
                       "golf_cmu64_01.bvh")
    res = subprocess.run([sys.executable, "-m", "sportsreg", "register", "--reference", ref,
                          "--video", str(cut), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 1
    assert res.stderr.strip() == (f"sportsreg register: error: {cut}: cannot be decoded as "
                                  "a video (unsupported or damaged)"), res.stderr
    assert not (tmp_path / "o").exists()
