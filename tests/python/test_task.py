"""`tmppi.Task`: a task defined in Python through collect, train and evaluate, natively;
and what it refuses, with errors that name what is wrong."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import tmppi
from conftest import ROOT


def line_dynamics(x, u):
    """x' = x + 0.1 u on a line."""
    return x + 0.1 * u


def line_cost(weight=1.0):
    def running_cost(x, u, goal):
        return weight * (x[:, 0] - goal) ** 2
    return running_cost


def line_success(x, goal):
    return np.abs(x[:, 0] - goal) < 0.05


def goals(seed):
    """From rest at 0 to the goal 1 + (seed mod 5) / 5."""
    return np.zeros(1), {"goal": 1.0 + (seed % 5) / 5.0}


def line(name="line", reset=goals, weight=1.0, **kwargs):
    return tmppi.Task(name, line_dynamics, line_cost(weight), 1, -1.0, 1.0, [[0.25]], reset,
                      steps=40, horizon=8, samples=64, success=line_success, **kwargs)


def plain(reset):
    """The line without parameters: to the goal 1."""
    return tmppi.Task("plain", line_dynamics, lambda x, u: (x[:, 0] - 1.0) ** 2, 1, -1.0, 1.0,
                      [[0.25]], reset, steps=10, horizon=8, samples=64)


TINY = dict(maps=4)
EVAL = dict(episodes=2, samples=[16], front_samples=[])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny dataset and model of the line task."""
    root = tmp_path_factory.mktemp("line")
    data = tmppi.collect(line(), out=root / "data", **TINY)
    model = tmppi.train(data, out=root / "model", epochs=2)
    return root, data, model


def test_a_task_goes_through_collect_train_and_evaluate(trained, tmp_path):
    root, data, model = trained
    task = line()
    assert task.params == {"goal": ()}
    assert data.manifest["task"] == "line"
    checksums = data.manifest["task_config"]["programs_sha256"]
    assert checksums == task.description["programs_sha256"]
    assert checksums["success"] is not None and checksums["terminal"] is None
    assert model.task == "line" and model.card["task_programs"] == checksums
    assert model.card["training"]["architecture"] == "mlp"
    # The features are the state and the parameters.
    assert data.features.shape[2] == 2
    ev = tmppi.evaluate(task, model, out=tmp_path / "eval", **EVAL)
    assert "**Verdict:**" in ev.report and "TransformerMPPI+candidate" in ev.report
    assert {r["method"] for r in ev.episodes} >= {"MPPI", "MPPI+shift", "TransformerMPPI"}
    assert {int(r["seed"]) for r in ev.episodes} == {1000000, 1000001}
    # Finished folders are verified and returned, not made again.
    again = tmppi.collect(line(), out=root / "data", **TINY)
    assert again.plans.tobytes() == data.plans.tobytes()
    assert tmppi.evaluate(task, model, out=tmp_path / "eval", **EVAL).report == ev.report
    # The model loads with its task, or from its dataset's record of the bounds.
    plan = tmppi.Model.load(model.path, task=task).predict(data.features[0])
    assert plan.tobytes() == model.predict(data.features[0]).tobytes()
    assert np.all(np.abs(plan) <= 1.0)


def test_the_start_is_resets_checked_and_each_function_takes_its_parameters(tmp_path):
    seen = []

    def reset(seed):
        seen.append(seed)
        return [0.0], {"goal": 1.5, "unused": np.ones((2, 3))}

    task = line(reset=reset)
    assert task.params == {"goal": (), "unused": (2, 3)}
    x, params = task.start(7)
    assert x.dtype == np.float32 and x.shape == (1,) and params["goal"] == np.float32(1.5)
    assert [p["size"] for p in task.description["params"]] == [1, 6]
    seen.clear()
    tmppi.collect(task, out=tmp_path / "data", maps=2)
    # Python is called for reset only, once an episode (and for the jobs' probes).
    assert set(seen) >= {100000, 100001} and len(seen) <= 2 + 3


def test_a_transformer_trains_on_a_tasks_data(trained, tmp_path):
    _, data, _ = trained
    model = tmppi.train(data, out=tmp_path / "model", epochs=1, architecture="transformer")
    assert model.card["training"].get("architecture", "transformer") == "transformer"
    with pytest.raises(ValueError, match="architecture"):
        tmppi.train(data, out=tmp_path / "other", architecture="cnn")


def test_the_teacher_collects_and_its_model_evaluates(tmp_path):
    task = line()
    data = tmppi.collect(task, out=tmp_path / "data", maps=2, teacher=True, teacher_samples=128)
    assert data.manifest["teacher"]["samples"] == 128
    model = tmppi.train(data, out=tmp_path / "model", epochs=1)
    assert model.labels == "teacher"
    study = tmppi.train(tmppi.collect(task, out=tmp_path / "study", maps=2),
                        out=tmp_path / "study-model", epochs=1)
    ev = tmppi.evaluate(task, study, teacher_model=model, out=tmp_path / "eval", **EVAL)
    assert "Teacher-TMPPI+candidate" in ev.report


def test_ctrl_c_stops_a_tasks_collection_and_the_same_call_resumes_it(tmp_path, ctrl_c):
    sent = []

    def slow(seed):
        if seed == 100005 and not sent:
            sent.append(seed)
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C, while the job runs
        time.sleep(0.01)
        return goals(seed)

    task = line(reset=slow)
    with pytest.raises(KeyboardInterrupt):
        tmppi.collect(task, out=tmp_path / "data", maps=40)
    # Stopped at a map, unfinished: no normalisers yet.
    assert not (tmp_path / "data" / "normaliser.json").exists()
    resumed = tmppi.collect(task, out=tmp_path / "data", maps=40)
    whole = tmppi.collect(line(), out=tmp_path / "whole", maps=40)
    assert resumed.plans.tobytes() == whole.plans.tobytes()
    assert resumed.features.tobytes() == whole.features.tobytes()


# -- what is refused ------------------------------------------------------------------


def test_a_reset_of_the_wrong_shape_is_refused_naming_reset_the_seed_and_the_shapes(tmp_path):
    with pytest.raises(ValueError, match=r"reset\(0\).*shape \(3,\).*\(1,\)"):
        plain(lambda seed: np.zeros(3))
    # A later episode's start: refused when the job reaches it, naming its seed.
    task = plain(lambda seed: np.zeros(1 if seed < 100001 else 2))
    with pytest.raises(ValueError, match=r"reset\(100001\).*shape \(2,\).*\(1,\)"):
        tmppi.collect(task, out=tmp_path / "data", maps=2)
    with pytest.raises(ValueError, match="tuple of 3"):
        plain(lambda seed: (np.zeros(1), {}, 3))


def test_a_reset_with_nan_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"reset\(0\).*non-finite"):
        plain(lambda seed: np.array([np.nan]))
    task = line(reset=lambda seed: (np.zeros(1), {"goal": np.nan if seed == 1000001 else 1.0}))
    data = tmppi.collect(task, out=tmp_path / "data", maps=2)
    model = tmppi.train(data, out=tmp_path / "model", epochs=1)
    with pytest.raises(ValueError, match=r"reset\(1000001\).*'goal'.*non-finite"):
        tmppi.evaluate(task, model, out=tmp_path / "eval", **EVAL)


def test_parameters_that_change_between_episodes_are_refused_naming_them(tmp_path):
    def growing(seed):
        return np.zeros(1), {"goal": 1.0, "centres": np.zeros((2 if seed < 100001 else 3, 2))}

    with pytest.raises(ValueError, match=r"reset\(100001\).*'centres'.*\(3, 2\).*\(2, 2\)"):
        tmppi.collect(line(reset=growing), out=tmp_path / "a", maps=2)

    def renamed(seed):
        return np.zeros(1), {"goal" if seed < 100001 else "target": 1.0}

    with pytest.raises(ValueError, match=r"reset\(100001\).*\['target'\].*\['goal'\].*missing 'goal'"):
        tmppi.collect(line(reset=renamed), out=tmp_path / "b", maps=2)


def test_a_reset_that_raises_is_named(tmp_path):
    def broken(seed):
        if seed > 0:
            raise ZeroDivisionError("no goal for this seed")
        return goals(seed)

    with pytest.raises(ValueError, match=r"reset\(100000\) raised ZeroDivisionError: no goal"):
        tmppi.collect(line(reset=broken), out=tmp_path / "data", maps=1)


def test_a_model_of_another_task_is_refused_naming_both(trained, tmp_path):
    _, _, model = trained
    with pytest.raises(ValueError, match=r"`line`.*`other`|`other`.*`line`") as refused:
        tmppi.evaluate(line("other"), model, out=tmp_path / "eval", **EVAL)
    # An input model is refused; another output folder is not the way out.
    assert "output folder" not in str(refused.value), refused.value


def test_a_task_whose_programs_changed_is_refused_naming_the_program(trained, tmp_path):
    root, data, model = trained
    changed = line(weight=2.0)  # another running cost, the same name
    assert changed.description["programs_sha256"]["stage"] != \
        data.manifest["task_config"]["programs_sha256"]["stage"]
    assert changed.description["programs_sha256"]["dynamics"] == \
        data.manifest["task_config"]["programs_sha256"]["dynamics"]
    with pytest.raises(ValueError, match=r"programs of `line`.*stage"):
        tmppi.evaluate(changed, model, out=tmp_path / "eval", **EVAL)
    with pytest.raises(ValueError, match=r"programs_sha256\.stage"):
        tmppi.collect(changed, out=root / "data", **TINY)


def test_a_model_that_does_not_trace_raises_a_trace_error_naming_the_function():
    def branching(x, u):
        if x[:, 0] > 0:
            return x
        return x + u

    with pytest.raises(tmppi.TraceError, match="branching") as e:
        tmppi.Task("t", branching, line_cost(), 1, -1.0, 1.0, [[0.25]], goals, steps=5)
    assert "'t'" in str(e.value)

    def arcsin_success(x, goal):
        return np.arcsin(x[:, 0]) > goal

    with pytest.raises(tmppi.TraceError, match="arcsin_success.*arcsin"):
        tmppi.Task("t", line_dynamics, line_cost(), 1, -1.0, 1.0, [[0.25]], goals, steps=5,
                   success=arcsin_success)


def test_bad_settings_are_refused_naming_them(trained, tmp_path):
    _, data, model = trained
    with pytest.raises(ValueError, match="noise_sigma must be diagonal"):
        tmppi.Task("t", line_dynamics, line_cost(), 1, -1.0, 1.0, [[0.25, 0.1], [0.1, 0.25]],
                   goals, steps=5)
    with pytest.raises(ValueError, match="'nav2d' is a built-in task's"):
        line("nav2d")
    with pytest.raises(ValueError, match="profile"):
        tmppi.collect(line(), out=tmp_path / "x", profile="quick")
    with pytest.raises(ValueError, match="profile"):
        tmppi.train(data, out=tmp_path / "m", profile="quick")
    with pytest.raises(ValueError, match="teacher_samples"):
        tmppi.collect("nav2d", out=tmp_path / "y", teacher_samples=10)
    with pytest.raises(ValueError, match="moving"):
        tmppi.evaluate(line(), model, out=tmp_path / "e", moving=[3], **EVAL)
    with pytest.raises(ValueError, match="task"):
        tmppi.collect(3, out=tmp_path / "z")
    with pytest.raises(ValueError, match="'other'"):
        tmppi.Model.load(model.path, task=line("other"))


@pytest.mark.parametrize("script", ["pendulum_task.py", "goal_task.py"])
def test_the_task_examples_collect_train_and_evaluate_at_tiny_sizes(script, tmp_path):
    args = ["--out", tmp_path, "--maps", "2", "--episodes", "2", "--samples", "16",
            "--collect-samples", "32", "--epochs", "1"]
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / script),
                        *map(str, args)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout}\n{r.stderr}"
    out = r.stdout
    assert "dataset:" in out and "model:" in out and "report:" in out
    assert "**Verdict:**" in out
    assert (tmp_path / "eval" / "report.md").is_file()
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert "programs_sha256" in manifest["task_config"]


def test_the_docs_task_example_runs_as_written(tmp_path, capsys):
    docs = (ROOT / "docs" / "python.md").read_text()
    blocks = [b.split("```", 1)[0] for b in docs.split("```python\n")[1:]]
    (block,) = [b for b in blocks if "tmppi.Task(" in b]
    # At a tiny size, into a temporary folder.
    code = block.replace('"runs/pendulum/', f'"{tmp_path}/').replace("maps=200", "maps=2")
    code = code.replace("samples=[50, 100, 200])", "samples=[16], episodes=2)")
    assert code != block
    namespace = {}
    exec(compile(code, "docs/python.md", "exec"), namespace)
    assert "**Verdict:**" in capsys.readouterr().out
    # Then its closed-loop use, on the model just trained.
    (loop,) = [b for b in blocks if "model=model" in b]
    namespace["x"] = np.array([np.pi, 0.0], np.float32)
    exec(compile(loop, "docs/python.md", "exec"), namespace)
    assert namespace["u"].shape == (1,) and namespace["mppi"].solution["chosen_candidate"] in (0, 1, 2)


def line_planner(model=None, weight=1.0, **kwargs):
    """tmppi.MPPI over the line task's own functions, with its settings."""
    return tmppi.MPPI(line_dynamics, line_cost(weight), 1, [[0.25]], num_samples=64, horizon=8,
                      u_min=-1.0, u_max=1.0, params={"goal": 1.4}, model=model, **kwargs)


def test_mppi_plans_with_a_tasks_learned_warm_start_in_ones_own_loop(trained):
    _, _, model = trained
    plain, learned = line_planner(), line_planner(model)
    replaced = line_planner(model, proposal="replace")
    x = np.zeros(1, np.float32)
    chosen = set()
    for _ in range(30):
        u = learned.command(x)
        chosen.add(learned.solution["chosen_candidate"])
        replaced.command(x)
        plain.command(x)
        x = line_dynamics(x[None], u[None])[0].astype(np.float32)
    # The learned plan is one of the candidates (0 the plan, 1 it shifted, 2 the network's),
    # and the planners with it plan otherwise than without.
    assert chosen <= {0, 1, 2} and chosen & {1, 2}, chosen
    assert not np.array_equal(replaced.U, plain.U)
    assert 0.3 < x[0] < 1.6, x  # on its way to the goal 1.4
    # reset forgets the history: the same episode again gives the same controls.
    learned.reset()
    again = line_planner(model)
    assert np.array_equal(learned.command(np.zeros(1, np.float32)),
                          again.command(np.zeros(1, np.float32)))


def test_mppi_refuses_a_model_of_other_functions_or_settings_naming_them(trained):
    _, _, model = trained
    with pytest.raises(ValueError, match="stage program differs"):
        line_planner(model, weight=2.0)
    with pytest.raises(ValueError, match="horizon"):
        tmppi.MPPI(line_dynamics, line_cost(), 1, [[0.25]], num_samples=64, horizon=9,
                   u_min=-1.0, u_max=1.0, params={"goal": 1.4}, model=model)
    with pytest.raises(ValueError, match="compile=False"):
        line_planner(model, compile=False)
    with pytest.raises(ValueError, match="proposal"):
        line_planner(model, proposal="mean")
    with pytest.raises(ValueError, match="candidates"):
        line_planner(model).command(np.zeros(1, np.float32), candidate=np.zeros((6, 8, 1)))
