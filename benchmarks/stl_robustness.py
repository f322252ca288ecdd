"""Speed of batched STL robustness: ours vs rtamt vs the plain-Python definition.

Prints two tables and optionally writes JSON:
  1. the paper's formulas, B = 10,000 traces of T = 25 samples, k = 4 channels, one thread;
  2. a bounded until with b = T/2 over T in {25, 100, 1000} and B in {1, 100, 10,000, 100,000}.

    OMP_NUM_THREADS=1 python benchmarks/stl_robustness.py --json docs/results/speed/bench_stl_robustness.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the brute-force reference lives with the tests
sys.path.insert(1, str(ROOT))

from torchrl_stl.stl import parse  # noqa: E402

from rtamt_bridge import rtamt_spec  # noqa: E402

SIGNALS = ("black", "red", "white", "yellow")
ER, EA, T_BAR = 0.9, 0.2, 24
FORMULAS = {
    "phi_a": "F[0,2] G[0,5] (red > 0.9)",
    "phi_b": "(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
    "phi_c": "F[0,3] (red > 0.9 & F[0,3] (black > 0.9 & F[0,4] (yellow > 0.9)))",
    "phi_1": f"F[0,{T_BAR}] (red > {ER}) & G[0,{T_BAR}] (yellow < {EA})",
    "phi_2": f"F[0,{T_BAR // 2}] (red > {ER}) & F[{T_BAR // 2},{T_BAR}] (white > {ER}) & G[0,{T_BAR}] (black < {EA})",
    "phi_3": f"F[0,{T_BAR // 3}] (red > {ER}) & F[{T_BAR // 3},{2 * T_BAR // 3}] (white > {ER}) & "
    f"F[{2 * T_BAR // 3},{T_BAR}] (black > {ER})",
}


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def rtamt_per_trace(phi, z, n: int) -> float:
    """Median seconds per trace of rtamt's offline discrete-time monitor (spec parsed once)."""
    spec = rtamt_spec(phi, SIGNALS)
    T = z.shape[1]
    ts = []
    for b in range(n):
        data = {"time": list(range(T))}
        for i, s in enumerate(SIGNALS):
            data[s] = z[b, :, i].tolist()
        t0 = time.perf_counter()
        spec.evaluate(data)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def reference_per_trace(phi, z, n: int) -> float:
    from stl_reference import rho

    traces = [z[b].tolist() for b in range(n)]
    t0 = time.perf_counter()
    for s in traces:
        rho(phi, s, 0)
    return (time.perf_counter() - t0) / n


def paper_table(B: int, repeats: int, n_rtamt: int, n_ref: int) -> list[dict]:
    g = torch.Generator().manual_seed(0)
    z = torch.rand(B, T_BAR + 1, len(SIGNALS), generator=g)
    rows = []
    for name, text in FORMULAS.items():
        phi = parse(text, signals=SIGNALS)
        ours = median_time(lambda: phi.robustness(z), repeats)
        rt = rtamt_per_trace(phi, z, n_rtamt) * B
        ref = reference_per_trace(phi, z, n_ref) * B
        rows.append({"formula": name, "text": str(phi), "B": B, "T": T_BAR + 1, "ours_ms": ours * 1e3,
                     "rtamt_ms_scaled": rt * 1e3, "reference_ms_scaled": ref * 1e3,
                     "speedup_vs_rtamt": rt / ours, "speedup_vs_reference": ref / ours})
    return rows


def until_table(Ts, Bs, max_elems: float) -> list[dict]:
    rows = []
    for T in Ts:
        phi = parse(f"(a > 0.2) U[0,{T // 2}] (b > 0.6)", signals=("a", "b"))
        for B in Bs:
            if B * T > max_elems:
                continue
            z = torch.rand(B, T, 2, generator=torch.Generator().manual_seed(1))
            reps = 3 if B * T >= 1e7 else 9
            t_root = median_time(lambda: phi.robustness(z), reps, warmup=1)
            t_trace = median_time(lambda: phi.robustness_trace(z), reps, warmup=1)
            rows.append({"T": T, "b": T // 2, "B": B, "robustness_ms": t_root * 1e3,
                         "robustness_trace_ms": t_trace * 1e3,
                         "trace_ns_per_sample": t_trace / (B * T) * 1e9})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--B", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=21)
    p.add_argument("--rtamt-traces", type=int, default=30)
    p.add_argument("--reference-traces", type=int, default=200)
    p.add_argument("--max-elems", type=float, default=1e8, help="skip until cases with B*T above this")
    p.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    if a.quick:
        a.B, a.repeats, a.rtamt_traces, a.reference_traces = 1000, 5, 3, 10
        Ts, Bs = (25, 100), (1, 100)
    else:
        Ts, Bs = (25, 100, 1000), (1, 100, 10_000, 100_000)

    paper = paper_table(a.B, a.repeats, a.rtamt_traces, a.reference_traces)
    print(f"Paper formulas: B = {a.B} traces, T = {T_BAR + 1}, k = 4, 1 thread (medians)")
    print(f"{'formula':8} {'ours ms':>9} {'rtamt ms':>10} {'ref ms':>9} {'x rtamt':>9} {'x ref':>7}")
    for r in paper:
        print(f"{r['formula']:8} {r['ours_ms']:9.3f} {r['rtamt_ms_scaled']:10.0f} {r['reference_ms_scaled']:9.0f} "
              f"{r['speedup_vs_rtamt']:9.0f} {r['speedup_vs_reference']:7.0f}")
    until = until_table(Ts, Bs, a.max_elems)
    print("\nBounded until (a > 0.2) U[0,T/2] (b > 0.6), 1 thread (medians)")
    print(f"{'T':>5} {'B':>7} {'rho(t=0) ms':>12} {'trace ms':>10} {'ns/sample':>10}")
    for r in until:
        print(f"{r['T']:5d} {r['B']:7d} {r['robustness_ms']:12.3f} {r['robustness_trace_ms']:10.3f} "
              f"{r['trace_ns_per_sample']:10.2f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"paper": paper, "until_scaling": until,
                                            "torch": torch.__version__, "threads": 1}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
