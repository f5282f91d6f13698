#!/usr/bin/env python3
"""The same top-5 retrieval in Chroma (the paper's vector store), on the same
vectors as `cargo bench --bench memory` (which writes them to
target/memory_bench/ when run with --bench). Prints p50/p99 per query and the
top-5 agreement with an exact numpy scan.

    pip install chromadb
    cargo bench --bench memory && python3 benches/chroma_retrieval.py
"""
import os
import sys
import time

import numpy as np

DIM = 384
HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "target", "memory_bench")


def load(name):
    path = os.path.join(HERE, name)
    if not os.path.exists(path):
        sys.exit(f"{path} is missing: run `cargo bench --bench memory` first")
    return np.fromfile(path, dtype="<f4").reshape(-1, DIM)


def main():
    import chromadb

    queries = load("queries.f32")
    for n in (1000, 10000):
        rows = load(f"rows_{n}.f32")
        client = chromadb.EphemeralClient()
        col = client.create_collection(f"bench{n}", metadata={"hnsw:space": "cosine"})
        step = 4000
        for i in range(0, len(rows), step):
            col.add(ids=[str(j) for j in range(i, min(i + step, len(rows)))],
                    embeddings=rows[i:i + step].tolist())
        times, agree = [], 0
        for q in queries:
            t = time.perf_counter()
            got = col.query(query_embeddings=[q.tolist()], n_results=5)
            times.append((time.perf_counter() - t) * 1e3)
            exact = np.argsort(-(rows @ q))[:5]
            agree += len(set(int(x) for x in got["ids"][0]) & set(int(x) for x in exact))
        times.sort()
        print(f"chroma {chromadb.__version__} top-5 over {n} rows, {len(queries)} queries: "
              f"p50 {times[len(times) // 2]:.3f} ms p99 {times[len(times) * 99 // 100]:.3f} ms; "
              f"top-5 overlap with exact {agree / (5 * len(queries)):.1%}")


if __name__ == "__main__":
    main()
