"""bench/peers/traced_nav.py: tmppi's navigation written in numpy, traced by tmppi.MPPI,
gives tmppi's own costs and collision flags on the samples `tmppi bench --export` writes."""

import copy
import importlib.util

import numpy as np
import pytest

from conftest import ROOT, cli

_spec = importlib.util.spec_from_file_location("traced_nav",
                                               ROOT / "bench" / "peers" / "traced_nav.py")
tn = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tn)


@pytest.fixture(scope="module")
def task(tmp_path_factory, tmppi_bin):
    """tmppi's exported navigation step (K = 256, H = 20), with the binary of this checkout."""
    folder = tmp_path_factory.mktemp("traced-nav") / "export"
    cli(tmppi_bin, "bench", "--task", "nav2d", "--samples", "50", "--steps", "1", "--threads",
        "1", "--export", folder, "--json")
    return tn.load_task(str(folder), "nav2d")


def test_the_traced_port_gives_tmppis_costs_and_flags_on_the_exported_samples(task):
    assert tn.planner(task).compiled
    # The export is a step where samples collide, so the collision test is covered.
    assert task.collided.sum() >= 0.05 * task.samples
    report = tn.crosscheck(task)
    for name in ("numpy_vs_tmppi", "traced_vs_tmppi", "traced_vs_numpy"):
        r = report[name]
        assert r["max_rel_diff"] <= 1e-5 and r["flags_differ"] == 0 and r["passed"], (name, r)
    assert report["passed"]
    # Fused as the kernel is, the traced programs compute what it computes, bit for bit.
    assert report["bitwise_equal_samples"] == task.samples


def test_the_traced_port_replans_the_built_in_planners_closed_loop(task):
    r = tn.closed_loop_check(task, [tn.EXPORT_MAP, tn.EXPORT_MAP + 3], steps=12, samples=64)
    assert r["passed"] and r["collided"] > 0 and r["steps"] == 24
    assert r["max_rel_diff"] == 0.0


def _without_discs(task):
    other = copy.copy(task)
    other.disc_centres = np.zeros((0, 2), np.float32)
    return other


@pytest.mark.parametrize("wrong", ["goal", "radius", "discs"])
def test_a_wrong_port_fails_the_check(task, wrong):
    if wrong == "goal":  # a goal 1 mm off
        model = tn.nav_model(task, goal=(task.goal[0], task.goal[1] + 1e-3))
    elif wrong == "radius":
        model = tn.nav_model(task, radius=0.9)
    else:  # the discs forgotten
        model = tn.nav_model(_without_discs(task))
    report = tn.crosscheck(task, model)
    assert not report["passed"]
    assert not report["numpy_vs_tmppi"]["passed"] and not report["traced_vs_tmppi"]["passed"]
    if wrong != "goal":
        assert report["traced_vs_tmppi"]["flags_differ"] > 0


def test_the_timing_runs_at_tiny_sizes(task):
    rows = tn.timing(task, None, samples=32, rounds=1, steps=2)
    assert len(rows) == 1 and rows[0]["traced_ms"] > 0 and rows[0]["builtin_ms"] > 0
