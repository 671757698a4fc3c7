"""k-NN benchmark at scale: sqlite-vec IVF against pgvector HNSW, through the store code the service uses.

Cells are perturbed real encodings (scripts/knn_vectors.py: NAIP dates and the Turku mosaic, ingested by the
service); queries are other perturbed real vectors. Each backend is loaded as ingestion loads it (k-means
centroids and lists, `save_ivf`, `write_cells` in batches, `publish_generation`, which builds pgvector's HNSW
index), then queried with `search(..., k=10)`. Recall@10 is against exact cosine search (numpy, in chunks).
Prints one table per size and the pgvector / sqlite-vec ratios of the same run; it is not a test.

Usage: nice -n 10 python scripts/bench_knn.py --sizes 100000,1000000 [--queries 200] [--backends sqlite,postgresql]
       [--ef-search 40,100,200] [--nprobe 4,8,16] [--index-memory 1536MB] [--chunk-index no|yes|both] [--reuse]
       [--data ../shared/data] [--cache ~/.cache/vnps-eval] [--work /tmp/knn-bench]
The real vectors are cached in CACHE/knn_real_vectors.npz (delete it to ingest again); WORK holds the databases.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from knn_vectors import CHUNK, Perturber, real_vectors, unit  # noqa: E402

import app.store.postgres.regions as pg_regions  # noqa: E402
import app.store.regions as sqlite_regions  # noqa: E402
from app.config import REPO_DIR  # noqa: E402
from app.store.database import Database, connect  # noqa: E402
from app.store.interfaces import RegionStore  # noqa: E402
from app.store.ivf import assign, list_count, probe, probe_count, train_centroids  # noqa: E402
from app.store.models import Cell  # noqa: E402
from workers.generation import WRITE_BATCH  # noqa: E402

if TYPE_CHECKING:
    from pgserver.postgres_server import PostgresServer

K = 10
GRID_COLS = 4096  # synthetic cells sit on a grid this wide: (row, col) identifies a cell in both stores
WARMUP = 10
DATA_SEED, QUERY_SEED = 1, 2
CHUNK_INDEX = ("CREATE INDEX IF NOT EXISTS cell_vectors_chunks_partition"
               " ON cell_vectors_chunks (partition00, chunk_id)")


@dataclass
class Result:
    """One backend at one size (and one search setting)."""

    backend: str
    setting: str
    cells: int
    load_s: float
    index_s: float
    bytes_total: int
    latencies_ms: list[float] = field(default_factory=list)
    recall: float = 0.0

    def p(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q))


def exact_top_k(data: np.ndarray, queries: np.ndarray, k: int = K) -> np.ndarray:
    """Indices of the k nearest rows by cosine for every query (Q x k), scanning the data in chunks."""
    q = unit(queries)
    best_sim = np.full((len(q), k), -np.inf, np.float32)
    best_idx = np.zeros((len(q), k), np.int64)
    for start in range(0, len(data), CHUNK):
        sims = q @ unit(data[start : start + CHUNK]).T
        top = np.argpartition(-sims, min(k, sims.shape[1] - 1), axis=1)[:, :k]
        all_sim = np.concatenate([best_sim, np.take_along_axis(sims, top, 1)], axis=1)
        all_idx = np.concatenate([best_idx, top + start], axis=1)
        keep = np.argsort(-all_sim, axis=1)[:, :k]
        best_sim, best_idx = np.take_along_axis(all_sim, keep, 1), np.take_along_axis(all_idx, keep, 1)
    return best_idx


def grid_cells(start: int, n: int) -> list[Cell]:
    """Cells for data rows start..start+n (their row/col name the row; the coordinates are not searched)."""
    return [Cell(0, i // GRID_COLS, i % GRID_COLS, float(i), 0.0, 0.0, 0.0) for i in range(start, start + n)]


def load(store: RegionStore, data: np.ndarray, centroids: np.ndarray, lists: np.ndarray) -> tuple[str, float, float]:
    """Write the cells as ingestion does and publish; (region id, write seconds, publish seconds)."""
    region = store.create_region("knn-bench", {})
    store.save_ivf(region.id, 1, centroids)
    t0 = time.perf_counter()
    for start in range(0, len(data), WRITE_BATCH):
        end = min(len(data), start + WRITE_BATCH)
        store.write_cells(region.id, 1, grid_cells(start, end - start), data[start:end], lists[start:end])
    t1 = time.perf_counter()
    store.publish_generation(region.id, 1, "")
    return region.id, t1 - t0, time.perf_counter() - t1


def measure(store: RegionStore, region_id: str, queries: np.ndarray, truth: np.ndarray, result: Result) -> Result:
    """Time `search` for every query (after a warm-up) and score its recall@10 against `truth`."""
    for q in queries[:WARMUP]:
        store.search(region_id, 1, q, K)
    hits = 0
    for q, want in zip(queries, truth, strict=True):
        t0 = time.perf_counter()
        found = store.search(region_id, 1, q, K)
        result.latencies_ms.append((time.perf_counter() - t0) * 1e3)
        got = {n.cell.row * GRID_COLS + n.cell.col for n in found}
        hits += len(got & {int(i) for i in want})
    result.recall = hits / (K * len(queries))
    return result


@contextmanager
def sqlite_probes(nprobe: int) -> Iterator[None]:
    """The SQLite store probing `nprobe` inverted lists per query instead of its `probe_count`."""
    original = sqlite_regions.probe
    sqlite_regions.probe = partial(probe, nprobe=nprobe)
    try:
        yield
    finally:
        sqlite_regions.probe = original


@contextmanager
def pg_ef_search(ef: int) -> Iterator[None]:
    """The PostgreSQL store searching with `hnsw.ef_search` = ef instead of HNSW_EF_SEARCH."""
    original = pg_regions.HNSW_EF_SEARCH
    pg_regions.HNSW_EF_SEARCH = ef
    try:
        yield
    finally:
        pg_regions.HNSW_EF_SEARCH = original


def bench_sqlite(work: Path, data: np.ndarray, index: tuple[np.ndarray, np.ndarray, float] | None,
                 queries: np.ndarray,
                 truth: np.ndarray, nprobes: list[int], chunk_index: bool = False) -> list[Result]:
    """sqlite-vec with the IVF partitions ingestion writes, one result per probe count.

    `index` None: query the region a previous run left in `work` (build times unknown).
    `chunk_index`: first index sqlite-vec's chunks table by partition (CHUNK_INDEX), which the shipped
    migrations do not: without it every insert and every probed list scans that table."""
    path = work / "knn.db"
    if index is None:  # reuse the database a previous run loaded with the same cells
        db = Database(path, REPO_DIR / "migrations")
        store = sqlite_regions.SqliteRegionStore(db)
        region = next((r for r in store.list_regions() if r.cells == len(data)), None)
        if region is None:
            raise SystemExit(f"{path} holds no region of {len(data)} cells to reuse")
        with db.read() as c:
            n_lists = int(c.execute("SELECT lists FROM region_ivf WHERE region_id = ?", (region.id,)).fetchone()[0])
        region_id, write_s, publish_s, kmeans_s = region.id, float("nan"), float("nan"), float("nan")
    else:
        for leftover in work.glob("knn.db*"):
            leftover.unlink()
        db = Database(path, REPO_DIR / "migrations")
        if chunk_index:
            with db.tx() as c:
                c.execute(CHUNK_INDEX)
        store = sqlite_regions.SqliteRegionStore(db)
        centroids, lists, kmeans_s = index
        n_lists = len(centroids)
        region_id, write_s, publish_s = load(store, data, centroids, lists)
    checkpoint = connect(path)
    checkpoint.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    checkpoint.close()
    size = sum(p.stat().st_size for p in work.glob("knn.db*"))
    results = []
    extra = ", chunk index" if chunk_index else ""
    for n in nprobes:
        n = n or probe_count(n_lists)
        own = " (the store's)" if n == probe_count(n_lists) else ""
        with sqlite_probes(n):
            results.append(measure(store, region_id, queries, truth, Result(
                "sqlite-vec IVF", f"{n_lists} lists, nprobe {n}{own}{extra}", len(data), write_s,
                kmeans_s + publish_s, size)))
    db.close()
    return results


def start_postgres(root: Path, shared_buffers: str) -> tuple[PostgresServer, str]:
    """A pgserver PostgreSQL (pgvector included) in `root` with `shared_buffers` set; (server, database URL)."""
    import pgserver
    import psycopg

    server = pgserver.get_server(root, cleanup_mode="stop")
    with psycopg.connect(server.get_uri(), autocommit=True) as c:
        c.execute(f"ALTER SYSTEM SET shared_buffers = '{shared_buffers}'")
    server.cleanup()  # restart so that shared_buffers applies
    server = pgserver.get_server(root, cleanup_mode="stop")
    with psycopg.connect(server.get_uri(), autocommit=True) as c:
        c.execute("DROP DATABASE IF EXISTS knn WITH (FORCE)")
        c.execute("CREATE DATABASE knn")
    return server, server.get_uri(database="knn")


def bench_postgres(work: Path, data: np.ndarray, index: tuple[np.ndarray, np.ndarray, float], queries: np.ndarray,
                   truth: np.ndarray, efs: list[int], shared_buffers: str) -> list[Result]:
    """pgvector with the HNSW index `publish_generation` builds, one result per ef_search."""
    from app.store.postgres.database import PgDatabase

    root = work / "pg"
    shutil.rmtree(root, ignore_errors=True)
    server, url = start_postgres(root, shared_buffers)
    try:
        db = PgDatabase(url, REPO_DIR / "migrations" / "postgres")
        store = pg_regions.PgRegionStore(db, pg_regions.INDEX_MEMORY)
        centroids, lists, kmeans_s = index
        region_id, write_s, publish_s = load(store, data, centroids, lists)
        with db.read() as c:
            row = c.execute("SELECT pg_total_relation_size(%s), pg_indexes_size(%s), (SELECT extversion FROM"
                            " pg_extension WHERE extname = 'vector'), current_setting('server_version')",
                            (f"cells_{region_id}",) * 2).fetchone()
        size = int(row[0]) if row else 0
        halfvec = "halfvec" if db.has_halfvec else "vector"
        results = []
        for ef in efs:
            with pg_ef_search(ef):
                results.append(measure(store, region_id, queries, truth, Result(
                    "pgvector HNSW", f"m {pg_regions.HNSW_M}, ef_c {pg_regions.HNSW_EF_CONSTRUCTION}, ef_search {ef}"
                    f" ({halfvec}, build memory {pg_regions.INDEX_MEMORY})", len(data), write_s, kmeans_s + publish_s,
                    size)))
        if row:
            print(f"  PostgreSQL {row[3]}, pgvector {row[2]}: the HNSW index is {int(row[1]):,} of the partition's"
                  f" {size:,} bytes", flush=True)
        db.close()
    finally:
        server.cleanup()
    return results


def table(results: list[Result]) -> str:
    """The results as a Markdown table, then the pgvector / sqlite-vec ratios of each pair of default settings."""
    lines = ["| backend | setting | cells | write s | index s | build s | p50 ms | p95 ms | recall@10 | bytes/cell |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.backend} | {r.setting} | {r.cells:,} | {r.load_s:.1f} | {r.index_s:.1f} |"
                     f" {r.load_s + r.index_s:.1f} | {r.p(50):.2f} | {r.p(95):.2f} | {r.recall:.3f} |"
                     f" {r.bytes_total / r.cells:.0f} |")
    return "\n".join(lines)


def ratios(sqlite: Result, pg: Result) -> str:
    """pgvector / sqlite-vec for latency, build time and size."""
    def ratio(f: Callable[[Result], float]) -> float:
        return f(pg) / max(f(sqlite), 1e-12)

    return (f"pgvector / sqlite-vec at {pg.cells:,} cells ({pg.setting} vs {sqlite.setting}): p50"
            f" {ratio(lambda r: r.p(50)):.2f}, p95 {ratio(lambda r: r.p(95)):.2f}, build"
            f" {ratio(lambda r: r.load_s + r.index_s):.2f}, bytes {ratio(lambda r: r.bytes_total):.2f},"
            f" recall {pg.recall:.3f} vs {sqlite.recall:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="100000", help="comma-separated cell counts")
    parser.add_argument("--queries", type=int, default=200)
    parser.add_argument("--backends", default="sqlite,postgresql")
    parser.add_argument("--nprobe", default="0",
                        help="sqlite-vec lists probed (comma-separated sweep; 0: the store's own probe_count)")
    parser.add_argument("--ef-search", default=str(pg_regions.HNSW_EF_SEARCH), help="pgvector ef_search sweep")
    parser.add_argument("--chunk-index", choices=("no", "yes", "both"), default="no",
                        help="sqlite-vec: index its chunks table by partition first (both: a run without, one with)")
    parser.add_argument("--reuse", action="store_true",
                        help="sqlite only: query the database the last run left in WORK (one size) instead of loading")
    parser.add_argument("--index-memory", default=pg_regions.INDEX_MEMORY,
                        help="maintenance_work_mem of the HNSW build (the store's INDEX_MEMORY)")
    parser.add_argument("--shared-buffers", default="2GB", help="the PostgreSQL server's shared_buffers")
    parser.add_argument("--data", type=Path, default=REPO_DIR.parent / "shared" / "data")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "vnps-eval")
    parser.add_argument("--work", type=Path, default=Path("/tmp/knn-bench"))
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    pg_regions.INDEX_MEMORY = args.index_memory
    backends = args.backends.split(",")
    real, source = real_vectors(args.data, args.cache)
    perturber = Perturber(real, source)
    print(f"real vectors: {len(real)} from {len(set(source.tolist()))} maps; neighbour spacing"
          f" {perturber.spacing:.3f}", flush=True)
    queries = perturber.chunk(QUERY_SEED, 0, args.queries)
    args.work.mkdir(parents=True, exist_ok=True)
    for size in sizes:
        if not list_count(size):
            raise SystemExit(f"{size} cells is below the IVF threshold: nothing to compare")
        data = np.empty((size, real.shape[1]), np.float32)
        for start, chunk in perturber.chunks(DATA_SEED, size):
            data[start : start + len(chunk)] = chunk
        t0 = time.perf_counter()
        truth = exact_top_k(data, queries)
        exact_ms = (time.perf_counter() - t0) * 1e3 / len(queries)
        print(f"{size:,} cells: exact search {exact_ms:.1f} ms per query (numpy, batched)", flush=True)
        results: list[Result] = []
        if args.reuse:
            if backends != ["sqlite"]:
                raise SystemExit("--reuse is for --backends sqlite")
            results += bench_sqlite(args.work, data, None, queries, truth, [int(n) for n in args.nprobe.split(",")])
            print(f"\n{size:,} cells\n" + table(results), flush=True)
            continue
        t0 = time.perf_counter()
        centroids = train_centroids(data, list_count(size))
        lists = assign(data, centroids)
        index = (centroids, lists, time.perf_counter() - t0)
        print(f"  k-means + lists {index[2]:.1f} s", flush=True)
        if "sqlite" in backends:
            for chunk_index in {"no": [False], "yes": [True], "both": [False, True]}[args.chunk_index]:
                results += bench_sqlite(args.work, data, index, queries, truth,
                                        [int(n) for n in args.nprobe.split(",")], chunk_index)
            print(table(results), flush=True)
        if "postgresql" in backends:
            results += bench_postgres(args.work, data, index, queries, truth,
                                      [int(e) for e in args.ef_search.split(",")], args.shared_buffers)
        print(f"\n{size:,} cells\n" + table(results), flush=True)
        sq = [r for r in results if r.backend.startswith("sqlite")]
        pg = [r for r in results if r.backend.startswith("pgvector")]
        if sq and pg:  # the product's own settings where the sweep has them
            sq.sort(key=lambda r: "(the store's)" not in r.setting)
            pg.sort(key=lambda r: f"ef_search {pg_regions.HNSW_EF_SEARCH} " not in r.setting)
            print(ratios(sq[0], pg[0]), flush=True)


if __name__ == "__main__":
    main()
