"""bench reverse (§8.4): the clip and the reference run backwards, compared frame by frame."""

import json
import types
from pathlib import Path

import numpy as np
import pytest

from sportsreg import cli
from sportsreg.commands import bench
from sportsreg.core import pipeline
from sportsreg.core.bvh import read_bvh
from sportsreg.core.camera import Camera

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
N = 12


@pytest.fixture
def fake_case(monkeypatch):
    """golf_cross59's settings (an open begin), a 40-frame reference and N masks
    that each carry their frame number; register is replaced by `calls`' fake."""
    reference = read_bvh(SAMPLE, scale=0.05644).frames(slice(0, 40))
    masks = np.zeros((N, 8, 16), bool)
    for t in range(N):
        masks[t, 0, :t + 1] = True            # frame t: t + 1 pixels in the first row
    data = {"reference": reference, "masks": masks, "fps": 30.0, "C_true": np.linspace(0, 39, N),
            "performer": types.SimpleNamespace(n_frames=N),
            "camera": Camera(0.0, 0.0, 50.0, (8.0, 4.0), (16, 8))}
    monkeypatch.setattr(bench, "prepare_case", lambda case, cache, log=None: Path("."))
    monkeypatch.setattr(bench, "load_case", lambda case, folder: data)
    calls = []

    def fake(run_dependent):
        def register(ref, masks, *, camera, fps, config, rng):
            calls.append({"root": ref.root.copy(), "masks": masks.copy(), "config": config,
                          "rng": rng})
            frame = masks[:, 0].sum(1) - 1.0              # each mask's own frame number
            # an error that builds up along the run, as a drifting tracker's would
            drift = 0.5 * np.arange(len(masks)) if run_dependent else 0.0
            return types.SimpleNamespace(error_deg=frame + drift)
        monkeypatch.setattr(pipeline, "register", register)
    return reference, calls, fake


def _run(tmp_path):
    out = tmp_path / "rev.json"
    assert cli.main(["bench", "reverse", "--case", "golf_cross59", "--cache", str(tmp_path),
                     "--json", str(out)]) == 0
    return json.loads(out.read_text())["cases"]["golf_cross59"]


def test_the_reverse_run_takes_the_clip_and_the_reference_backwards(tmp_path, fake_case):
    reference, calls, fake = fake_case
    fake(run_dependent=False)
    fig = _run(tmp_path)
    forward, backward, reseeded = calls
    np.testing.assert_array_equal(backward["masks"], forward["masks"][::-1])
    np.testing.assert_array_equal(backward["root"], reference.root[::-1])
    assert forward["config"].open_begin and not forward["config"].open_end
    assert backward["config"].open_end and not backward["config"].open_begin
    assert reseeded["rng"] == forward["rng"] + 1 and backward["rng"] == forward["rng"]
    # the same errors frame by frame once the backward run is turned round
    assert fig["reverse"]["mean_abs_diff_deg"] == 0.0 and fig["reverse"]["within_1deg"] == 1.0
    assert fig["frames"] == N


def test_an_error_that_builds_up_along_the_run_is_seen(tmp_path, fake_case, capsys):
    _, _, fake = fake_case
    fake(run_dependent=True)
    fig = _run(tmp_path)
    # forward t + 0.5 t, backward (turned round) t + 0.5 (N - 1 - t)
    want = 0.5 * np.abs(2 * np.arange(N) - (N - 1))
    assert fig["reverse"]["mean_abs_diff_deg"] == pytest.approx(want.mean())
    assert fig["reverse"]["max_abs_diff_deg"] == pytest.approx(want.max())
    assert fig["reverse"]["within_1deg"] == pytest.approx(np.mean(want <= 1.0))
    assert fig["next_seed"]["mean_abs_diff_deg"] == 0.0
    assert "clip and reference run backwards" in capsys.readouterr().out


def test_given_reference_boundaries_are_mirrored():
    config = pipeline.Config(boundaries=(0, 10, 25, 39), open_end=True)
    back = bench.reversed_config(config, 40)
    assert back.boundaries == (0, 14, 29, 39)
    assert back.open_begin and not back.open_end
    assert bench.reversed_config(pipeline.Config(), 40).boundaries is None
