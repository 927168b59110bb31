"""faiss database: exact flat L1 vs IVF L1 on 100k x 256-d descriptors, 1k queries.

Descriptors are clustered like real ones (a mixture of Gaussians around random centres,
L2-normalised onto the unit sphere, as G's output is): uniform random vectors in 256-d have
no neighbours worth finding, and IVF looks either hopeless or trivially good on them. Queries
are fresh draws from the same mixture. IVF recall@1 = the fraction of queries whose IVF top-1
is the exact top-1. Target (DESIGN, "CPU budget"): recall >= 0.99 at >= 10x the speed.

    .venv/bin/python benchmarks/bench_faiss.py [--n 100000] [--queries 1000] [--nprobe 16 48]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from retrieval.index import DescriptorIndex, IndexConfig, build_index, default_nlist


def clustered(rng: np.random.Generator, n: int, centres: np.ndarray, spread: float) -> np.ndarray:
    """``[n, dim]`` unit vectors: a random centre each plus isotropic noise, renormalised."""
    pick = rng.integers(0, len(centres), size=n)
    x = centres[pick] + spread * rng.standard_normal((n, centres.shape[1])).astype(np.float32)
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def timed_search(
    index: DescriptorIndex, queries: np.ndarray, k: int, repeats: int
) -> tuple[np.ndarray, float]:
    """Indices ``[Q, k]`` and milliseconds per query (batched search, as the localizer does).

    The best of ``repeats`` runs: the machines are shared, and the minimum is the least
    disturbed by other jobs.
    """
    index.search(queries[:10], k)  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, idx = index.search(queries, k)
        best = min(best, time.perf_counter() - t0)
    return idx, 1000.0 * best / len(queries)


def main() -> int:
    import faiss

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="database size")
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--dim", type=int, default=256)
    parser.add_argument("--clusters", type=int, default=2000, help="mixture components")
    parser.add_argument("--spread", type=float, default=0.05, help="per-dimension noise std")
    parser.add_argument("--nlist", type=int, default=None, help="default: 4 sqrt(N)")
    parser.add_argument("--nprobe", type=int, nargs="+", default=[8, 16, 32])
    parser.add_argument("--repeats", type=int, default=2, help="timings: best of this many")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="faiss OpenMP threads (default: all cores; 1 is steadier on a shared machine)",
    )
    args = parser.parse_args()
    if args.threads:
        faiss.omp_set_num_threads(args.threads)

    rng = np.random.default_rng(args.seed)
    centres = rng.standard_normal((args.clusters, args.dim)).astype(np.float32)
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    db = clustered(rng, args.n, centres, args.spread)
    queries = clustered(rng, args.queries, centres, args.spread)
    poses = np.broadcast_to(np.eye(4), (args.n, 4, 4))
    places = np.zeros(args.n, dtype=np.int64)

    flat = build_index(db, poses, places, IndexConfig(metric="l1", kind="flat"))
    exact, flat_ms = timed_search(flat, queries, 1, args.repeats)

    nlist = args.nlist or default_nlist(args.n)
    t0 = time.perf_counter()
    ivf = build_index(db, poses, places, IndexConfig(metric="l1", kind="ivf", nlist=nlist))
    build_s = time.perf_counter() - t0

    print(
        f"faiss {faiss.__version__}, {faiss.omp_get_max_threads()} thread(s); "
        f"database {args.n} x {args.dim} (clustered: {args.clusters} centres, spread "
        f"{args.spread}), {args.queries} queries, top-1"
    )
    print(f"IVF L1: nlist {nlist}, trained + filled in {build_s:.1f} s")
    print(f"{'index':<22}{'ms/query':>10}{'speed-up':>10}{'recall@1':>10}  verdict")
    print(f"{'flat L1 (exact)':<22}{flat_ms:>10.3f}{1.0:>10.1f}{1.0:>10.3f}  reference")
    passed = False
    for nprobe in args.nprobe:
        ivf.index.nprobe = min(nprobe, nlist)
        found, ivf_ms = timed_search(ivf, queries, 1, args.repeats + 1)
        recall = float((found[:, 0] == exact[:, 0]).mean())
        speedup = flat_ms / ivf_ms
        ok = recall >= 0.99 and speedup >= 10.0
        passed |= ok
        name = f"IVF L1 nprobe {nprobe}"
        verdict = "PASS" if ok else "FAIL"
        print(f"{name:<22}{ivf_ms:>10.3f}{speedup:>10.1f}{recall:>10.3f}  {verdict}")
    print(f"target recall@1 >= 0.99 at >= 10x: {'PASS' if passed else 'FAIL'}")
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
