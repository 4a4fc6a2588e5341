"""`sportsreg bench`: bad options are named before anything is measured."""

import pytest

from sportsreg import cli
from sportsreg.commands import bench


@pytest.mark.parametrize("argv, message", [
    (["--repeat", "0"], "--repeat must be a whole number >= 1, got 0"),
    (["--samples", "-5"], "--samples must be a whole number >= 1, got -5"),
    (["candidates", "--descent", "-1"], "--descent must be a whole number >= 0, got -1"),
])
def test_bad_numbers_are_named_before_any_measuring(argv, message, capsys, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("the bench started measuring")

    monkeypatch.setattr(bench, "bench_silhouette", no_work)
    monkeypatch.setattr(bench, "run_candidates", no_work)
    assert cli.main(["bench"] + argv) == 1
    assert message in capsys.readouterr().err


def test_a_json_that_cannot_be_written_is_named_before_any_measuring(tmp_path, capsys,
                                                                       monkeypatch):
    monkeypatch.setattr(bench, "bench_silhouette",
                        lambda **k: pytest.fail("the bench started measuring"))
    (tmp_path / "jdir").mkdir()
    assert cli.main(["bench", "silhouette", "--json", str(tmp_path / "jdir")]) == 1
    assert "--json must name a file; this is a folder" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert cli.main(["bench", "silhouette", "--json", str(tmp_path / "afile" / "x.json")]) == 1
    err = capsys.readouterr().err
    assert "--json: cannot make its folder" in err and ".tmp-" not in err
