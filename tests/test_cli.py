"""The main job: ``python -m bmppc_control paper --out DIR``."""

import subprocess
import sys

from bmppc_control.paper.cli import main


def test_paper_job_writes_figure_and_report(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--T", "12", "--points", "601"]) == 0
    out = capsys.readouterr().out
    assert "modified constraints (PC) held: True" in out
    assert "paper about [-0.007, -0.005]" in out and "Radau" in out
    png = tmp_path / "paper.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000
    assert "Theorem 2 bounds held: True" in (tmp_path / "paper_report.txt").read_text()


def test_module_entry_point_help():
    res = subprocess.run([sys.executable, "-m", "bmppc_control", "--help"],
                         capture_output=True, text=True, check=True)
    assert "paper" in res.stdout


def test_bad_arguments_are_refused_before_any_simulation(tmp_path, capsys, monkeypatch):
    import pytest

    from bmppc_control.paper import cli

    def must_not_run(*args):
        raise AssertionError("the simulation ran")

    monkeypatch.setattr(cli, "run_paper", must_not_run)
    monkeypatch.setattr(cli, "run_study", must_not_run)
    afile = tmp_path / "a_file"
    afile.write_text("")
    for argv, text in ((["paper", "--out", str(afile)], "is a file, not a folder"),
                       (["paper", "--out", str(afile / "sub")], "is a file, not a folder"),
                       (["paper", "--T", "nan"], "--T must be a final time"),
                       (["paper", "--T", "inf"], "--T must be a final time"),
                       (["paper", "--points", "1"], "--points must be between"),
                       (["study", "montecarlo", "--jobs", "0"], "--jobs must be a nonzero")):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert text in capsys.readouterr().err, argv


def test_ctrl_c_exits_with_one_line(tmp_path, capsys, monkeypatch):
    from bmppc_control.paper import cli

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_paper", interrupted)
    assert main(["paper", "--out", str(tmp_path)]) == 130
    assert capsys.readouterr().err == "bmppc: interrupted\n"


def test_compare_job_runs_every_controller_with_the_new_columns(tmp_path, capsys):
    """``bmppc compare`` on a short horizon: every controller of the comparison (MPC
    included) in the table, the unbiased columns written, the overlay figure drawn."""
    import warnings

    from bmppc_control.paper.example import comparison_scenarios

    with warnings.catch_warnings():
        warnings.filterwarnings(    # python-control's MPC solver notes
            "ignore", "unable to solve optimal control problem", UserWarning)
        assert main(["compare", "--out", str(tmp_path), "--T", "0.5", "--points", "51"]) == 0
    capsys.readouterr()
    header, *rows = (tmp_path / "compare.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == list(comparison_scenarios())
    for col in ("int|usat|", "TV(usat)", "saturated time [s]", "max|e| [1 s..t*)",
                "peak|u| commanded"):
        assert col in header.split(",")
    assert "ended" in (tmp_path / "compare.txt").read_text()     # plain PPC's exit at 0.33 s
    assert (tmp_path / "compare_all.png").stat().st_size > 50_000
