"""The main job: ``python -m bmppc_control paper --out DIR``."""

import subprocess
import sys

from bmppc_control.cli import main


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
