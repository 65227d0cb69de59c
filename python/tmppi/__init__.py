"""tmppi from Python: the study's tasks as gymnasium environments, the MPPI planner
over them (and TransformerMPPI with a trained model), datasets and models.

MPPI samples K noisy control sequences around a mean plan, rolls each out through the
dynamics, and averages them with weights exp(-cost / lambda). Dynamics, costs and the
planner run in Rust; arrays come back as float32 numpy arrays.

    import tmppi
    env = tmppi.make("nav2d")
    planner = tmppi.Planner(env, samples=500)
    episode = tmppi.run_episode(env, planner, seed=3)   # = `tmppi run --seed 3 --samples 500`
    episode.termination, episode.steps, episode.states.shape
"""

from __future__ import annotations

import warnings

from . import _tmppi
from ._tmppi import vector_unit

__version__ = _tmppi.__version__

# The planner gives the same plans on every vector unit, but on an x86-64 CPU without
# AVX2 and FMA many times slower: say so rather than be silently slow.
_slow_baseline = _tmppi.slow_baseline_warning()
if _slow_baseline is not None:
    warnings.warn(_slow_baseline, RuntimeWarning)

# The parts, after the warning (as before the split: it comes before gymnasium's import).
# The underscore helpers are re-exported too: `tmppi._floats` and the like keep working.
from ._arrays import _F32, _floats, _vector  # noqa: E402
from .envs import Episode, TaskEnv, _core, _EnvBase, _gym, make, tasks  # noqa: E402
from .learn import (  # noqa: E402
    Dataset,
    Evaluation,
    Model,
    _folder,
    collect,
    evaluate,
    train,
)
from .mppi import MPPI, _Callbacks  # noqa: E402
from .planner import _LEARNED, Planner, methods, run_episode  # noqa: E402
from .task import Task  # noqa: E402
from .trace import TraceError  # noqa: E402

__all__ = [
    "make",
    "MPPI",
    "Task",
    "TaskEnv",
    "Planner",
    "Episode",
    "run_episode",
    "Dataset",
    "Model",
    "Evaluation",
    "collect",
    "train",
    "evaluate",
    "tasks",
    "methods",
    "vector_unit",
    "TraceError",
]
