"""Python's arguments are Python (issue 38, item 7): numpy scalars are numbers; a bool
is not a number, a float not an integer, NaN and infinity not a setting, a negative
count or a seed past 2**64 - 1 not a value; each refused as a TypeError or ValueError
that names the Python argument, before anything runs. And the files the Python side
reads itself are read bounded (a FIFO, a device, a huge file refused by name)."""

import os
import pathlib

import numpy as np
import pytest

import tmppi
from tmppi import _files

KW = dict(nx=1, noise_sigma=[[1.0]], num_samples=16, horizon=4, u_min=-1.0, u_max=1.0)


def dynamics(x, u):
    return x + 0.1 * u


def running_cost(x, u):
    return x[:, 0] ** 2


def mppi(**kwargs):
    return tmppi.MPPI(dynamics, running_cost, **dict(KW, **kwargs))


def reset(seed):
    return np.array([float(seed % 3) - 1.0])


def task(**kwargs):
    options = dict(steps=5, horizon=4, samples=16)
    options.update(kwargs)
    return tmppi.Task("args-line", dynamics, running_cost, 1, -1.0, 1.0, [[0.25]], reset,
                      **options)


CLAP = ("--", "For more information", "Usage:", "a value is required", "unexpected argument",
        "possible values", "<MAPS>")


# Numpy values are numbers.

def test_numpy_int64_samples_is_accepted():
    planner = mppi(num_samples=np.int64(50), horizon=np.int32(6))
    assert (planner.K, planner.T) == (50, 6) and planner.config["samples"] == 50
    env = tmppi.make("point")
    assert tmppi.Planner(env, samples=np.int64(50)).config["samples"] == 50


def test_numpy_float_and_zero_d_array_temperature_are_accepted():
    assert mppi(lambda_=np.float32(0.5)).config["temperature"] == 0.5
    assert mppi(lambda_=np.array(0.25)).config["temperature"] == 0.25
    env = tmppi.make("point")
    assert tmppi.Planner(env, temperature=np.float64(0.5)).config["temperature"] == 0.5


def test_numpy_values_in_config_reach_the_engine():
    planner = mppi(iterations=np.int64(2), exploration=np.float32(0.5),
                   smoothing={"enabled": np.bool_(True), "window": np.int32(5),
                              "order": np.array(3)})
    assert planner.config["iterations"] == 2 and planner.config["exploration"] == 0.5
    assert planner.config["smoothing"] == {"enabled": True, "window": 5, "order": 3}


def test_numpy_seed_and_numpy_array_of_samples_are_accepted(tmp_path):
    planner = mppi(seed=np.uint64(7))
    planner.reset(seed=np.int64(8))
    assert planner.seed == 8
    # The samples pass the checks: the error is the missing model's.
    with pytest.raises(ValueError, match="cannot load the model"):
        tmppi.evaluate("nav2d", tmp_path / "no-model", out=tmp_path / "e",
                       samples=np.array([50, 100]), first_seed=np.uint64(5))


def test_largest_u64_seed_is_accepted():
    planner = mppi(seed=2**64 - 1)
    planner.command([0.5])
    env = tmppi.make("point")
    env.reset(seed=2**64 - 1)
    assert env.map_seed == 2**64 - 1


# NaN and infinity.

def test_nan_temperature_is_value_error_naming_it():
    with pytest.raises(ValueError, match=r"^lambda_: expected a finite number > 0, got nan$"):
        mppi(lambda_=float("nan"))
    with pytest.raises(ValueError, match=r"^temperature: expected a finite number > 0, got nan"):
        tmppi.Planner(tmppi.make("point"), temperature=float("nan"))
    with pytest.raises(ValueError, match=r"^lambda_: .* got nan"):
        task(lambda_=np.float32("nan"))


def test_inf_config_value_is_value_error_naming_it():
    with pytest.raises(ValueError, match=r"^exploration: expected a finite number, got inf"):
        mppi(exploration=float("inf"))
    with pytest.raises(ValueError, match=r"^exploration: .* got -inf"):
        task(exploration=-np.inf)
    with pytest.raises(ValueError, match=r"^u_init\[0\]: .* got inf"):
        mppi(u_init=[np.inf])


def test_nan_noise_std_is_value_error_naming_its_entry():
    with pytest.raises(ValueError, match=r"^noise_std\[1\]: expected a finite number > 0, got nan"):
        tmppi.Planner(tmppi.make("point"), noise_std=[1.0, float("nan")])


def test_float_beyond_float32_is_value_error_naming_it():
    with pytest.raises(ValueError, match=r"^lambda_: .*float32"):
        mppi(lambda_=1e39)


def test_nan_track_scale_is_value_error_naming_it(tmp_path):
    with pytest.raises(ValueError, match=r"^track_scale: expected a finite number > 0, got nan"):
        tmppi.evaluate("racing", tmp_path / "m", out=tmp_path / "e", track_scale=float("nan"))
    with pytest.raises(ValueError, match=r"^track_scale: "):
        tmppi.make("racing", track_scale=float("inf"))


# Booleans are not numbers; numbers are not flags.

def test_bool_maps_is_type_error(tmp_path):
    with pytest.raises(TypeError, match=r"^maps: expected a positive integer, got True \(bool\)$"):
        tmppi.collect("nav2d", out=tmp_path / "d", maps=True)
    assert not (tmp_path / "d").exists()


def test_bool_samples_is_type_error():
    with pytest.raises(TypeError, match=r"^num_samples: .* got True \(bool\)"):
        mppi(num_samples=True)
    with pytest.raises(TypeError, match=r"^samples: .* got np.True_|^samples: .*bool_"):
        tmppi.Planner(tmppi.make("point"), samples=np.bool_(True))


def test_bool_config_count_is_type_error_naming_it():
    with pytest.raises(TypeError, match=r"^iterations: expected a positive integer, got True"):
        mppi(iterations=True)
    with pytest.raises(TypeError, match=r"^threads: .* got False \(bool\)"):
        tmppi.Planner(tmppi.make("point"), threads=False)


def test_bool_temperature_is_type_error():
    with pytest.raises(TypeError, match=r"^lambda_: expected a finite number > 0, got True"):
        mppi(lambda_=True)


def test_int_for_a_flag_is_type_error(tmp_path):
    with pytest.raises(TypeError, match=r"^teacher: expected True or False, got 1 \(int\)"):
        tmppi.collect("nav2d", out=tmp_path / "d", teacher=1)
    with pytest.raises(TypeError, match=r"^step_dependent_dynamics: .* got 'yes' \(str\)"):
        mppi(step_dependent_dynamics="yes")


# Floats are not integers.

def test_float_nx_is_type_error():
    with pytest.raises(TypeError, match=r"^nx: expected a positive integer, got 1.5 \(float\)$"):
        mppi(nx=1.5)


def test_integral_float_nx_is_type_error_too():
    with pytest.raises(TypeError, match=r"^nx: expected a positive integer, got 2.0 \(float\)$"):
        mppi(nx=2.0)
    with pytest.raises(TypeError, match=r"^steps: .* got np.float64\(5.0\)|^steps: .*float64"):
        task(steps=np.float64(5.0))


def test_float_smoothing_window_is_type_error_naming_the_field():
    with pytest.raises(TypeError, match=r"^smoothing.window: expected a positive integer, got 5.5"):
        tmppi.Planner(tmppi.make("point"), smoothing={"enabled": True, "window": 5.5})


def test_float_in_a_list_of_samples_is_type_error_naming_its_index(tmp_path):
    with pytest.raises(TypeError, match=r"^samples\[1\]: expected a positive integer, got 2.5"):
        tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e", samples=[50, 2.5])


def test_single_int_for_a_list_of_samples_is_type_error(tmp_path):
    with pytest.raises(TypeError, match=r"^samples: expected a list of integers, got 50 \(int\)"):
        tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e", samples=50)


def test_float_epochs_is_type_error(tmp_path):
    with pytest.raises(TypeError, match=r"^epochs: .* got 3.0 \(float\)"):
        tmppi.train(tmp_path / "d", out=tmp_path / "m", epochs=3.0)


# Out of range.

def test_negative_first_seed_is_value_error(tmp_path):
    with pytest.raises(ValueError, match=r"^first_seed: expected a non-negative integer, got -1$"):
        tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e", first_seed=-1)


def test_seed_above_u64_is_value_error():
    with pytest.raises(ValueError, match=rf"^seed: .* at most 2\*\*64 - 1 .* got {2**64}$"):
        mppi(seed=2**64)
    with pytest.raises(ValueError, match=r"^seed: "):
        tmppi.make("point").reset(seed=2**64)
    planner = tmppi.Planner(tmppi.make("point"), samples=16)
    with pytest.raises(ValueError, match=r"^seed: "):
        planner.reset(2**64)
    with pytest.raises(ValueError, match=r"^seed: .* got -3"):
        tmppi.run_episode(tmppi.make("point"), planner, seed=-3)


def test_negative_count_is_value_error_not_overflow_error(tmp_path):
    for call, name in [
        (lambda: tmppi.collect("nav2d", out=tmp_path / "d", maps=-1), "maps"),
        (lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e", episodes=-1),
         "episodes"),
        (lambda: tmppi.Planner(tmppi.make("point"), samples=-1), "samples"),
        (lambda: mppi(num_samples=-5), "num_samples"),
        (lambda: tmppi.make("nav2d", moving_obstacles=-1), "moving_obstacles"),
    ]:
        with pytest.raises(ValueError) as e:
            call()
        assert not isinstance(e.value, OverflowError)
        assert str(e.value).startswith(f"{name}: expected a "), str(e.value)


def test_zero_count_is_value_error_naming_it(tmp_path):
    with pytest.raises(ValueError, match=r"^maps: expected a positive integer, got 0$"):
        tmppi.collect("nav2d", out=tmp_path / "d", maps=0)
    with pytest.raises(ValueError, match=r"^teacher_iterations: .* got 0"):
        tmppi.collect(task(), out=tmp_path / "d", teacher_iterations=0)


def test_no_clap_text_reaches_python(tmp_path):
    """No command line is parsed: every refusal names the Python argument, and none
    carries a flag, a usage line or clap's wording."""
    (tmp_path / "empty").mkdir()
    calls = [
        ("maps", lambda: tmppi.collect("nav2d", out=tmp_path / "d", maps=True)),
        ("maps", lambda: tmppi.collect("nav2d", out=tmp_path / "d", maps=-1)),
        ("maps", lambda: tmppi.collect("nav2d", out=tmp_path / "d", maps="3")),
        ("samples", lambda: tmppi.collect("nav2d", out=tmp_path / "d", samples=0)),
        ("teacher", lambda: tmppi.collect("nav2d", out=tmp_path / "d", teacher="yes")),
        ("task", lambda: tmppi.collect("nav3d", out=tmp_path / "d")),
        ("profile", lambda: tmppi.collect("nav2d", out=tmp_path / "d", profile=3)),
        ("out", lambda: tmppi.collect("nav2d", out=True)),
        ("epochs", lambda: tmppi.train(tmp_path / "empty", out=tmp_path / "m", epochs=-1)),
        ("architecture", lambda: tmppi.train(tmp_path / "empty", out=tmp_path / "m",
                                             architecture=1)),
        ("data", lambda: tmppi.train(3, out=tmp_path / "m")),
        ("first_seed", lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e",
                                              first_seed=-1)),
        ("first_seed", lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e",
                                              first_seed=2**64)),
        ("episodes", lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e",
                                            episodes=2.0)),
        ("samples", lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e",
                                           samples=[])),
        ("moving[0]", lambda: tmppi.evaluate("nav2d", tmp_path / "m", out=tmp_path / "e",
                                             moving=[-1])),
        ("front_samples[0]", lambda: tmppi.evaluate(task(), tmp_path / "m", out=tmp_path / "e",
                                                    front_samples=[True])),
        ("model", lambda: tmppi.evaluate("nav2d", None, out=tmp_path / "e")),
    ]
    for name, call in calls:
        with pytest.raises((TypeError, ValueError)) as e:
            call()
        message = str(e.value)
        assert message.startswith(f"{name}: "), (name, message)
        assert not any(text in message for text in CLAP), (name, message)
    assert not (tmp_path / "d").exists() and not (tmp_path / "e").exists()


# The files the Python side reads.

def evaluation_folder(root: pathlib.Path) -> pathlib.Path:
    folder = root / "eval"
    folder.mkdir()
    (folder / "report.md").write_text("# report\n")
    (folder / "episodes.csv").write_text("method,seed,cost\nMPPI,1,2.5\n")
    return folder


def test_an_evaluation_folder_reads_its_report_and_tables(tmp_path):
    ev = tmppi.Evaluation(evaluation_folder(tmp_path))
    assert ev.report == "# report\n"
    assert ev.episodes == [{"method": "MPPI", "seed": 1, "cost": 2.5}]


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_evaluation_csv_linked_to_dev_zero_is_refused(tmp_path):
    folder = evaluation_folder(tmp_path)
    (folder / "by_samples.csv").symlink_to("/dev/zero")
    ev = tmppi.Evaluation(folder)
    with pytest.raises(ValueError, match=r"by_samples\.csv: is a character device, not a "
                                         r"regular file"):
        ev.table("by_samples")
    (folder / "episodes.csv").unlink()
    (folder / "episodes.csv").symlink_to("/dev/zero")
    with pytest.raises(ValueError, match=r"episodes\.csv: is a character device"):
        tmppi.Evaluation(folder)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_evaluation_report_that_is_a_fifo_is_refused_without_opening_it(tmp_path):
    # Opening a FIFO for reading blocks until a writer comes: this test would hang.
    folder = evaluation_folder(tmp_path)
    (folder / "report.md").unlink()
    os.mkfifo(folder / "report.md")
    with pytest.raises(ValueError, match=r"report\.md: is a FIFO, not a regular file"):
        tmppi.Evaluation(folder)


def test_evaluation_csv_that_is_a_folder_is_refused(tmp_path):
    folder = evaluation_folder(tmp_path)
    (folder / "paired.csv").mkdir()
    with pytest.raises(ValueError, match=r"paired\.csv: is a folder"):
        tmppi.Evaluation(folder).table("paired")


def test_evaluation_csv_larger_than_the_cap_is_refused_before_reading(tmp_path):
    folder = evaluation_folder(tmp_path)
    with open(folder / "front.csv", "wb") as f:  # sparse: no disk used
        f.truncate(_files.MAX_READ_BYTES + 1)
    with pytest.raises(ValueError, match=rf"front\.csv: is {_files.MAX_READ_BYTES + 1} bytes, "
                                         rf"larger than the {_files.MAX_READ_BYTES} bytes"):
        tmppi.Evaluation(folder).table("front")


def test_table_name_that_is_a_path_is_refused(tmp_path):
    ev = tmppi.Evaluation(evaluation_folder(tmp_path))
    with pytest.raises(ValueError, match=r"^name: "):
        ev.table("../eval/episodes")
    with pytest.raises(TypeError, match=r"^name: "):
        ev.table(3)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_dataset_manifest_linked_to_dev_zero_is_refused_by_train(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "manifest.json").symlink_to("/dev/zero")
    with pytest.raises(ValueError, match=r"manifest\.json: is a character device"):
        tmppi.train(data, out=tmp_path / "m")
    assert not (tmp_path / "m").exists()
