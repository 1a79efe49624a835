"""Where a sweep's members run: in this process, a local process pool, or a Dask cluster.

The unit of work is a chunk of member ids (`run_chunk`, a top-level function of picklable
arguments, so a pool or a Dask worker runs the same code): its members are built from the
spec, grouped into batched passes (`batched`) of at most ``batch`` members, and turned into
rows. ``batch = 1`` runs each member through `simulate.run` itself. Every engine yields
(chunk's rows) as chunks finish; the order of rows is restored by member id when saved.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator, Sequence
from typing import Any

from dedc_hil.analysis.sweep import batched, members
from dedc_hil.analysis.sweep.spec import Spec, member_scenario

Rows = list[dict[str, Any]]


def _one_blas_thread() -> Any:
    """BLAS on one thread: the core's products are tiny (a (B*N, 2) by (2, 2)), and OpenBLAS
    threads on them made a pass 4.5x slower on the 2-CPU machine (BENCHMARKS.md, sweep).
    The thread count changes no bits: each row is computed alike."""
    try:
        from threadpoolctl import threadpool_limits
    except ModuleNotFoundError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def run_chunk(spec: Spec, ids: Sequence[int], batch: int) -> Rows:
    with _one_blas_thread():
        return _run_chunk(spec, ids, batch)


def _run_chunk(spec: Spec, ids: Sequence[int], batch: int) -> Rows:
    if batch <= 1:
        return [members.run_member(spec, k) for k in ids]
    scenarios = {k: member_scenario(spec, k) for k in ids}
    rows = []
    for group in batched.groups(scenarios, batch):
        def row(i: int, cols: members.Columns, q_final, group=group) -> dict[str, Any]:
            return members.row(spec, group[i], scenarios[group[i]], cols, q_final)

        rows += batched.run_pass([scenarios[k] for k in group], row)
    return rows


def chunks(ids: Sequence[int], size: int) -> list[list[int]]:
    return [list(ids[i : i + size]) for i in range(0, len(ids), size)]


def in_process(spec: Spec, work: list[list[int]], batch: int) -> Iterator[Rows]:
    for ids in work:
        yield run_chunk(spec, ids, batch)


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group: the parent stops the sweep, the workers
    # must not each print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def process_pool(spec: Spec, work: list[list[int]], batch: int, workers: int) -> Iterator[Rows]:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
    try:
        futures = [pool.submit(run_chunk, spec, ids, batch) for ids in work]
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


CONNECT_TIMEOUT_S = 10.0


def connect(address: str, timeout_s: float | None = None) -> Any:
    """A Client of the Dask scheduler at ``address``, before anything is written or run; an
    address that does not answer is one line (ConfigError), not a traceback after 30 s."""
    from distributed import Client

    from dedc_hil.config import ConfigError

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S if timeout_s is None else timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address}: no Dask scheduler answers ({exc})") from None


def dask_cluster(spec: Spec, work: list[list[int]], batch: int, address: Any) -> Iterator[Rows]:
    """Chunks as tasks on a running Dask scheduler (an address, or a Client/LocalCluster)."""
    from distributed import Client, as_completed

    client = address if isinstance(address, Client) else Client(address)
    try:
        spec_future = client.scatter(spec, broadcast=True)
        futures = [
            client.submit(run_chunk, spec_future, ids, batch, pure=False) for ids in work
        ]
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.cancel(futures)
    finally:
        if client is not address:
            client.close()
