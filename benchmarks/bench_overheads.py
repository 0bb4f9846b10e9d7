"""The per-operation costs behind the loop's design choices, as JSON lines.

    python benchmarks/bench_overheads.py [--calls 20000]

- ``subnormal``: µs for ``exp`` of (B, 78) RBF exponents and for a leaky update ``z = 0.999 z + phi``,
  with normal values and with far-tail ones (results below the smallest normal float), each with
  subnormals kept and flushed to zero (the loop flushes them while it runs).
- ``dispatch``: µs a call of the same few small operations eager, compiled by TorchScript and by
  ``torch.compile`` (its compile time is printed too), one torch thread.
"""

import argparse
import json
import time

import torch


def per_call(fn, calls: int) -> float:
    """µs a call of ``fn()``, the best of three rounds after a warm-up."""
    for _ in range(20):
        fn()
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return 1e6 * best


def sample(phi: torch.Tensor, W: torch.Tensor, z: torch.Tensor, arg: torch.Tensor) -> torch.Tensor:
    """A few small operations of a sample: basis, output, filter and weight update."""
    torch.exp(arg, out=phi)
    nu = torch.linalg.vecdot(phi, W)
    z.lerp_(phi, 0.01)
    return W.mul_(0.9999).addcmul_(nu.unsqueeze(1), z, value=-1e-3)


def subnormal_lines(calls: int) -> list[dict]:
    """exp and a leaky update over (B, 78), normal against far-tail values, kept and flushed."""
    lines = []
    for dtype, tail in ((torch.float64, -740.0), (torch.float32, -100.0)):
        for batch in (1, 1024):
            line = {"bench": "subnormal", "dtype": str(dtype).split(".")[1], "batch": batch}
            for name, lo in (("normal", tail + 60.0), ("tail", tail)):
                arg = torch.linspace(lo, lo + 30.0, 78 * batch, dtype=dtype).reshape(batch, 78)
                phi = torch.exp(arg)
                z = phi.clone()
                for flush in (False, True):
                    torch.set_flush_denormal(flush)
                    mode = "flushed" if flush else "kept"
                    line[f"us_exp_{name}_{mode}"] = round(per_call(lambda: torch.exp(arg, out=phi), calls // batch), 2)
                    line[f"us_update_{name}_{mode}"] = round(
                        per_call(lambda: z.mul_(0.999).add_(phi), calls // batch), 2)
                torch.set_flush_denormal(False)
            lines.append(line)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with torch.inference_mode():
        for line in subnormal_lines(args.calls):
            print(json.dumps(line), flush=True)
        dt = torch.float64
        phi, W, z, x = (torch.rand(1, 78, dtype=dt) for _ in range(4))
        scripted = torch.jit.script(sample)
        start = time.perf_counter()
        compiled = torch.compile(sample)
        compiled(phi, W, z, x)
        compile_s = time.perf_counter() - start
        line = {"bench": "dispatch", "ops": 6}
        for name, fn in (("eager", sample), ("torchscript", scripted), ("torch_compile", compiled)):
            line[f"us_{name}"] = round(per_call(lambda fn=fn: fn(phi, W, z, x), args.calls // 4), 2)
        line["torch_compile_first_call_s"] = round(compile_s, 2)
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
