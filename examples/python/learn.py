#!/usr/bin/env python3
"""The learned warm start from Python, end to end on a small navigation study: collect
MPPI's plans on training maps, train the transformer on them, drive an episode with it,
and evaluate it against MPPI on held-out maps. Each cell is one command of the `tmppi`
binary, run in-process with its guarantees: run the script again and every finished
folder is verified and reused; Ctrl-C stops a stage, and the next run resumes it.

    python examples/python/learn.py [--out runs/python-learn]   # about 2 s; 0.2 s again

(1.6-2.4 s on an AMD EPYC with AVX-512, 2 cores, 2026-12-25; `tmppi.collect` etc. with
the `quick` profile, as docs/python.md shows them, take about 40 s there.)

The profile below is far smaller than the study's (`quick`): its model does not beat
MPPI, it shows the path. `tmppi reproduce --task nav2d` runs the study itself.
"""

# %% Settings: a profile is data (TOML), checked before anything runs; the tasks it
# leaves out cannot be run with it.
import argparse
import pathlib

import numpy as np

import tmppi

PROFILE = """
name = "python-example"

[nav2d.collect]
maps = 12
samples = 100
maps_per_shard = 4

[nav2d.train]
d_model = 32
heads = 2
encoder_layers = 1
decoder_layers = 1
feed_forward = 64
dropout = 0.1
batch_size = 64
learning_rate = 1e-3
epochs = 8
patience = 3
seed = 0
huber_delta = 1.0

[nav2d.eval]
episodes = 4
samples = [50, 100]
moving_obstacles = [0]
"""

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/python-learn"))
out = parser.parse_args().out
out.mkdir(parents=True, exist_ok=True)
profile = out / "profile.toml"
profile.write_text(PROFILE)

# %% Collect: MPPI on the training maps; each step's feature history and plan.
data = tmppi.collect("nav2d", out=out / "data", profile=profile)
print(f"dataset: {len(data)} examples, features {data.features.shape}, plans {data.plans.shape}")

# %% Train: teacher forcing, Huber loss, early stopping on the validation loss.
model = tmppi.train(data, out=out / "model", profile=profile)
card = model.card
print(f"model: best validation loss {card['best_validation_loss']:.4f} at epoch "
      f"{card['best_epoch']} (predicting the mean: {card['mean_baseline_loss']:.4f})")

# %% Predict: the plan the model proposes for a window of the dataset, beside MPPI's.
window, mppi_plan = data.features[0], data.plans[0]
print("predicted first controls", np.round(model.predict(window)[:3].astype(float), 3).tolist())
print("MPPI's first controls   ", np.round(mppi_plan[:3].astype(float), 3).tolist())

# %% Drive: TransformerMPPI on a held-out map (seeds from 1000000 on are never trained on).
env = tmppi.make("nav2d")
planner = tmppi.Planner(env, samples=50, model=model)
episode = tmppi.run_episode(env, planner, seed=1_000_000)
print(f"{planner.method}: {episode.termination} after {episode.steps} steps, cost {episode.cost:.1f}")

# %% Evaluate: every method on the same held-out maps, the compute-matched baselines,
# paired comparisons with intervals, pictures and a report.
evaluation = tmppi.evaluate("nav2d", model, out=out / "eval", profile=profile)
for row in evaluation.table("by_samples"):
    print({k: row[k] for k in ("method", "samples", "successes", "mean_cost") if k in row})
print(f"report: {evaluation.path / 'report.md'}")
