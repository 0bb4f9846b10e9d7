"""The hand-written peers of benchmarks/peers/ simulate the same fig7 loop as nnaug.

Each peer runs the first 20 s of fig7 in float64 (open loop, the lead alone from 7 s, the adaptive
element from 14 s) and must reproduce the trajectory of the ``nnaug`` command to a relative RMS of
1e-6 on y, u, y_m, ‖Ŵ‖ and nu_ad; the members of a batch must each follow the run of their own gain.
A peer whose package is not installed is skipped."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import rel_rms, script

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path[:0] = [str(BENCHMARKS / "peers"), str(BENCHMARKS)]
import bench_candidates  # noqa: E402
import torch_fig7  # noqa: E402

import fig7_setup  # noqa: E402

T_FINAL = 20.0
SIGNALS = ("y", "u", "y_m", "w_norm", "nu_ad")
TOLERANCE = 1e-6
#: peer module -> the package it needs
PEERS = {"numba_fig7": "numba", "jax_fig7": "jax"}


def peer_module(name: str):
    pytest.importorskip(PEERS[name])
    return importlib.import_module(name)


@pytest.fixture(scope="module")
def nnaug_fig7(tmp_path_factory) -> dict[str, np.ndarray]:
    """The first 20 s of fig7 as the ``nnaug`` command writes them."""
    run_dir = tmp_path_factory.mktemp("fig7")
    r = script("nnaug", "experiment=fig7", f"sim.t_final={T_FINAL}", "baseline=false", f"hydra.run.dir={run_dir}")
    assert r.returncode == 0, r.stderr
    with np.load(run_dir / "trajectory.npz") as f:
        return {name: f[name] for name in f.files}


@pytest.mark.parametrize("name", PEERS)
def test_peer_reproduces_nnaug(name, nnaug_fig7):
    peer = peer_module(name).fig7(T_FINAL, dtype=np.float64)
    np.testing.assert_array_equal(peer["t"], nnaug_fig7["t"])
    errors = {signal: rel_rms(peer[signal][0], nnaug_fig7[signal]) for signal in SIGNALS}
    assert all(err <= TOLERANCE for err in errors.values()), errors


@pytest.mark.parametrize("name", PEERS)
def test_peer_batch_members_follow_their_own_gain(name):
    """A member of a batch with gain Γ runs as the single run with that Γ (Numba: on one thread or two,
    exactly)."""
    peer = peer_module(name)
    blocks, signals = fig7_setup.sampled_blocks(np.float64), fig7_setup.scenario(fig7_setup.grid(T_FINAL))
    gammas = fig7_setup.gains(3)
    batch = peer.prepare(blocks, gammas, *signals, record_every=10, threads=2)()
    for b, gamma in enumerate(gammas):
        single = peer.prepare(blocks, [gamma], *signals, record_every=10, threads=1)()
        for signal in SIGNALS:
            if name == "numba_fig7":
                np.testing.assert_array_equal(batch[signal][b], single[signal][0], err_msg=signal)
            else:
                assert rel_rms(batch[signal][b], single[signal][0]) <= 1e-12, signal


def test_torch_peer_eager_reproduces_nnaug():
    """The torch peer's eager loop (benchmarks/peers/torch_fig7.py) over 1.5 s of fig7 from rest at 13.5 s (the
    lead alone, then the adaptive element's switch-on at 14 s) reproduces nnaug's native engine; its compiled
    candidates are measured by benchmarks/bench_candidates.py, not tested here."""
    t0, steps = 13.5, 1500
    reference = bench_candidates.nnaug_window(t0, steps)
    k0 = round(t0 / fig7_setup.DT)
    out = torch_fig7.prepare(fig7_setup.sampled_blocks(np.float64), fig7_setup.GAMMA,
                             *fig7_setup.scenario(fig7_setup.grid()[k0:k0 + steps]))()
    errors = {signal: rel_rms(out[signal][0], reference[signal]) for signal in SIGNALS}
    assert all(err <= TOLERANCE for err in errors.values()), errors
