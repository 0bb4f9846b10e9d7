"""nnaug against the hand-written peers of its fig7 loop (``benchmarks/peers``), measured back to back in one
process: the loop seconds of one whole fig7 run (one member, float64, every sample recorded), and config-steps/s
(members x samples per second of loop time) of a window of fig7 with the element on, for each batch size and
dtype.

    python benchmarks/bench_peers.py                        # B = 1, 16, 256, 1024, 4096 x float32, float64
    python benchmarks/bench_peers.py --batches 1024 --dtypes float32 --steps 3000
    python benchmarks/bench_peers.py --markdown             # also the table of docs/performance.md

Every figure is the median of ``--repeat`` runs after a first one (compilation excluded, as for the peers).
nnaug runs with ``sim.engine=native`` and the threads a run of that batch has (``sim.threads=null``); the
Numba peer with 2 threads. JAX runs only where it is installed. One JSON line per measurement, then one
``bench: peers_table`` line with nnaug's ratio to each peer.
"""

import argparse
import json
import sys
from pathlib import Path

import bench_loop

sys.path.insert(0, str(Path(__file__).with_name("peers")))
import numba_fig7  # noqa: E402

import fig7_setup  # noqa: E402

PEERS = {"numba": numba_fig7}
try:
    import jax_fig7  # noqa: E402

    PEERS["jax"] = jax_fig7
except ImportError:  # JAX is optional: the table then has the Numba peer only
    pass


def nnaug_fig7(repeat: int) -> dict:
    """Loop seconds of nnaug's whole fig7 run (one member, float64, every sample recorded)."""
    line = bench_loop.measure(1, 45000, "float64", "cpu", "none", 1, "native", repeat=repeat + 1)[0]
    return {"tool": "nnaug", "loop_s": line["wall_s"]}


def peer_fig7(name: str, repeat: int) -> dict:
    threads = 2 if name == "numba" else None
    line = fig7_setup.measure(name, PEERS[name].prepare, 1, 45000, 0.0, "float64", repeat, 1, threads)
    return {"tool": name, "loop_s": line["loop_s"]}


def nnaug_point(batch: int, dtype: str, steps: int, repeat: int) -> dict:
    line = bench_loop.measure(batch, steps, dtype, "cpu", "gamma", 10, "native", t0=14.0, repeat=repeat + 1)[0]
    return {"tool": "nnaug", "config_steps_per_s": line["config_steps_per_s"], "threads": line["threads"]}


def peer_point(name: str, batch: int, dtype: str, steps: int, repeat: int) -> dict:
    threads = 2 if name == "numba" else None
    line = fig7_setup.measure(name, PEERS[name].prepare, batch, steps, 14.0, dtype, repeat, 10, threads)
    return {"tool": name, "config_steps_per_s": line["config_steps_per_s"], "threads": threads}


def markdown(rows: list[dict]) -> str:
    """The table of docs/performance.md: one row per figure, one column per tool, nnaug's ratio to each peer."""
    peers = [p for p in PEERS if any(p in r for r in rows)]
    head = ["figure", "nnaug", *peers, *(f"nnaug / {p}" for p in peers)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        big = r["unit"] != "s"
        cell = (lambda v: f"{v / 1e6:.2f} M") if big else (lambda v: f"{v:.4f} s")
        ratio = (lambda p: r["nnaug"] / r[p]) if big else (lambda p: r[p] / r["nnaug"])
        lines.append("| " + " | ".join([r["figure"], cell(r["nnaug"]), *(cell(r[p]) for p in peers),
                                         *(f"{ratio(p):.2f}x" for p in peers)]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,16,256,1024,4096")
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--steps", type=int, default=3000, help="samples of each batch point's window")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-fig7", action="store_true", help="skip the whole fig7 run")
    parser.add_argument("--markdown", action="store_true", help="print the docs' table at the end")
    args = parser.parse_args()
    rows = []
    if not args.no_fig7:
        row = {"figure": "fig7 loop, one run, float64 (s)", "unit": "s"}
        for line in [nnaug_fig7(args.repeat), *(peer_fig7(p, args.repeat) for p in PEERS)]:
            print(json.dumps({"bench": "peers_fig7", **line}), flush=True)
            row[line["tool"]] = line["loop_s"]
        rows.append(row)
    for dtype in args.dtypes.split(","):
        for batch in (int(b) for b in args.batches.split(",")):
            row = {"figure": f"B = {batch} {dtype}, config-steps/s", "unit": "steps/s"}
            for line in [nnaug_point(batch, dtype, args.steps, args.repeat),
                         *(peer_point(p, batch, dtype, args.steps, args.repeat) for p in PEERS)]:
                print(json.dumps({"bench": "peers_loop", "batch": batch, "dtype": dtype, "steps": args.steps, **line}),
                      flush=True)
                row[line["tool"]] = line["config_steps_per_s"]
            rows.append(row)
    ratios = [{"figure": r["figure"], **{f"nnaug_over_{p}": round(r[p] / r["nnaug"] if r["unit"] == "s" else
                                                                   r["nnaug"] / r[p], 3) for p in PEERS if p in r}}
              for r in rows]
    print(json.dumps({"bench": "peers_table", "rows": ratios}), flush=True)
    if args.markdown:
        print(markdown(rows))


if __name__ == "__main__":
    main()
