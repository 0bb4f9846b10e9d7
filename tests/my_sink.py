"""An output of one's own: the weight norm of every member at the end of each phase as CSV (docs/extending.md)."""

from pathlib import Path

import numpy as np

from nnaug.atomic import save_csv
from nnaug.sinks import FinishedRun, Sink


class PhaseWeights(Sink):
    """``phase_weights.csv``: one row a member, ‖Ŵ‖ at the end of each phase of the scenario."""

    def write(self, run: FinishedRun) -> list[Path]:
        t, w = run.trajectory.signals["t"], np.atleast_2d(run.trajectory.signals["w_norm"])
        ends = {name: max(t1 for _, t1 in intervals) for name, intervals in run.phases.items()}
        rows = [{"member": b, **{name: float(w[b, max(0, np.searchsorted(t, end) - 1)]) for name, end in ends.items()}}
                for b in range(w.shape[0])]
        path = run.run_dir / "phase_weights.csv"
        save_csv(path, rows)
        return [path]
