"""The Python examples run as a reader would run them."""

import subprocess
import sys
import time

from conftest import ROOT


def run(script, *args):
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / script), *map(str, args)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_the_learning_example_collects_trains_drives_and_evaluates(tmp_path):
    started = time.monotonic()
    out = run("learn.py", "--out", tmp_path)
    # Its docstring, the README and docs/python.md say about 2 s (on 2 cores); a loose
    # bound, for loaded machines, that still catches a profile grown to minutes.
    assert time.monotonic() - started < 60, "the stated time no longer holds"
    assert "dataset:" in out and "model:" in out and "report:" in out
    assert (tmp_path / "eval" / "report.md").is_file()
    # Run again: every stage finds its finished folder and verifies it.
    assert run("learn.py", "--out", tmp_path) == out


def test_the_pendulum_example_swings_up(tmp_path):
    out = run("pendulum.py")
    assert "K = 1000: cost" in out and "not upright" not in out
