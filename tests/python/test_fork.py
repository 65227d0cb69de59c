"""A forked child's commands and planners: they finish (or fail cleanly) within seconds,
whatever the parent ran before the fork (issue 38: a forked child's `collect` hung)."""

import gc
import multiprocessing
import os
import pathlib
import subprocess
import sys
import signal
import time
import traceback
import warnings

import pytest

import tmppi
from conftest import tiny_profile

#: How long a child may take: the issue's bound.
CHILD_SECONDS = 10.0


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
    """What the parent runs before each fork: a command (its thread pool started) and
    planners on their own pool and on rayon's global pool (their threads started)."""
    root = tmp_path_factory.mktemp("fork")
    profile = root / "tiny.toml"
    profile.write_text(tiny_profile())
    data = tmppi.collect("nav2d", out=root / "data", profile=profile).path
    env = tmppi.make("nav2d")
    planners = {t: tmppi.Planner(env, samples=256, threads=t) for t in (2, None)}
    for planner in planners.values():
        env.reset(seed=1)
        planner.reset(1)
        planner.command(env)
    return {"root": root, "profile": profile, "data": data, "env": env, "planners": planners}


def in_forked_child(work) -> None:
    """Runs `work` in a forked child; fails if the child fails or is not done within
    CHILD_SECONDS (it is then killed)."""
    with warnings.catch_warnings():
        # Python warns that forking a process with threads may deadlock: what is tested.
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:
        code = 1
        try:
            work()
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(code)
    deadline = time.monotonic() + CHILD_SECONDS
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0, "the child failed (its stderr above)"
            return
        time.sleep(0.02)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    pytest.fail(f"the forked child was not done within {CHILD_SECONDS} s")


def test_a_forked_childs_collect_finishes(parent):
    out = parent["root"] / "child-data"
    in_forked_child(lambda: tmppi.collect("nav2d", out=out, profile=parent["profile"]))
    # The child's dataset is the parent's, bit for bit.
    assert tmppi.Dataset.open(out).plans.tobytes() == tmppi.Dataset.open(parent["data"]).plans.tobytes()


def test_a_forked_childs_train_finishes(tmp_path):
    """In a fresh process that collected (its pools started) but never trained."""
    script = f"""
import os, sys, time
sys.path.insert(0, {str(pathlib.Path(__file__).parent)!r})
import tmppi, test_fork
from conftest import tiny_profile
root = pathlib.Path({str(tmp_path)!r})
profile = root / "tiny.toml"
profile.write_text(tiny_profile())
data = tmppi.collect("nav2d", out=root / "data", profile=profile).path
test_fork.in_forked_child(lambda: tmppi.train(data, out=root / "model", profile=profile))
assert tmppi.Model.load(root / "model").history > 0
"""
    done = subprocess.run([sys.executable, "-c", "import pathlib\n" + script],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_a_forked_childs_train_after_the_parent_trained_fails_at_once(parent):
    """The tensor library's pools, started by the parent's training, are gone in the
    child: a clear error at once, naming the way out, and no folder written."""
    tmppi.train(parent["data"], out=parent["root"] / "parent-model", profile=parent["profile"])
    out = parent["root"] / "child-model-after-training"
    message = parent["root"] / "child-error.txt"

    def train():
        try:
            tmppi.train(parent["data"], out=out, profile=parent["profile"])
        except ValueError as e:
            message.write_text(str(e))

    in_forked_child(train)
    assert "fork" in message.read_text() and "spawn" in message.read_text()
    assert not out.exists()


def test_a_forked_childs_evaluate_finishes(parent):
    model = parent["root"] / "model"
    tmppi.train(parent["data"], out=model, profile=parent["profile"])
    # The child loads and runs the model (its planners need no tensor library's pools).
    out = parent["root"] / "child-eval"
    in_forked_child(
        lambda: tmppi.evaluate("nav2d", model, out=out, profile=parent["profile"], episodes=2)
    )
    assert (out / "report.md").is_file()


@pytest.mark.parametrize("threads", [2, None], ids=["own-pool", "rayon-pool"])
def test_a_forked_childs_planners_made_before_the_fork_plan_the_same(parent, threads):
    """A planner whose threads were started before the fork plans on the calling thread in
    the child: the same plans, bit for bit."""
    env, planners = parent["env"], parent["planners"]
    env.reset(seed=3)
    planners[threads].reset(3)
    expected = planners[threads].command(env).tobytes()
    result = parent["root"] / f"child-plan-{threads}.bin"

    def plan():
        planner = planners[threads]
        env.reset(seed=3)
        planner.reset(3)
        result.write_bytes(planner.command(env).tobytes())
        tmppi.run_episode(env, planner, seed=4)
        # Dropped in the child (its pool's helpers are not there to be joined).
        del planner, planners[threads]
        gc.collect()

    in_forked_child(plan)
    assert result.read_bytes() == expected


def _collect_in_worker(args):
    out, profile = args
    return str(tmppi.collect("nav2d", out=out, profile=profile).path)


def test_a_fork_pools_workers_finish(parent):
    """A multiprocessing pool with the fork start method (the parent's pools started)."""
    outs = [(parent["root"] / f"pool-{i}", parent["profile"]) for i in range(2)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with multiprocessing.get_context("fork").Pool(2) as pool:
            done = pool.map_async(_collect_in_worker, outs)
            paths = done.get(timeout=2 * CHILD_SECONDS)
    assert paths == [str(out) for out, _ in outs]
