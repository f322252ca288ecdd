"""Speed of the LTL2Action formula encoders on one PPO minibatch (forward + backward), one thread.

Variants: the RGCN with messages by ``index_add`` ("scatter", the default) or by per-relation
adjacency matrices ("dense"), each with the minibatch's distinct trees encoded once (the default)
or every row encoded ("no dedup"); and the GRU ablation. The minibatch holds 2048 rows drawn from
the 36 training formulas and their progressions (what a training batch holds).

    OMP_NUM_THREADS=1 python benchmarks/ltl2action_encoder.py --json docs/results/speed/bench_ltl2action_encoder.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from torchrl_stl.ltl import FormulaTable, LTLVocabulary, UntilSampler, progress
from torchrl_stl.modules.ltl_encoder import LTLGraphEncoder, LTLGRUEncoder


def batch(rows: int, seed: int = 0):
    colors = ("black", "red", "white", "yellow")
    table = FormulaTable(LTLVocabulary(colors), max_nodes=32)
    forms = UntilSampler(colors).all_formulas()
    more = [progress(f, {c}) for f in forms for c in colors]
    ids = table.intern_all([f for f in forms + more if len(str(f)) > 5])
    g = torch.Generator().manual_seed(seed)
    pick = ids[torch.randint(len(ids), (rows,), generator=g)]
    return table, table.graph(pick)


def timeit(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    table, g = batch(args.rows)
    tok, par, edge = g["tokens"], g["parent"], g["edge"]
    results = []

    def run(name, enc, call):
        def step():
            enc.zero_grad()
            call(enc).sum().backward()

        ms = 1000 * timeit(step, args.repeats)
        results.append({"variant": name, "ms_per_minibatch": round(ms, 3)})
        print(f"{name:28s} {ms:8.2f} ms")

    for impl in ("scatter", "dense"):
        enc = LTLGraphEncoder(table.vocab.size, impl=impl)
        run(f"rgcn {impl}", enc, lambda e: e(tok, par, edge))
        run(f"rgcn {impl}, no dedup", enc, lambda e: e.encode_trees(tok, par, edge))
    run("gru (ablation)", LTLGRUEncoder(table.vocab.size), lambda e: e(tok, par, edge))
    distinct = len({tuple(r) for r in tok.tolist()})
    print(f"rows {args.rows}, distinct trees {distinct}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": args.rows, "distinct_trees": distinct, "threads": 1, "results": results}, fh, indent=2)


if __name__ == "__main__":
    main()
