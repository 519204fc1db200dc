"""The local backend of a dataset build: shard tasks in a spawn process pool.

    run_local(spec, todo, groups, workers, on_done, bar)

Each worker gets the `WorkerSpec` once (pickled by the pool's initializer), loads the body
once, and sends progress counts to the driver over a queue. The pool's workers start with
`THREAD_ENV` in their environment; the driver's own environment is restored once they have
started. Workers exit by themselves when the driver dies, even by SIGKILL (`die_with_parent`). ``workers=0`` runs the shards in this process (for debugging).
"""

from __future__ import annotations

import os

from gnochi_core.dataset.plan import WorkerSpec
from gnochi_core.dataset.shard import THREAD_ENV, build_shard, worker_body
from gnochi_core.util.procs import die_with_parent

__all__ = ["run_local"]

_WORKER: dict = {}


def _init_worker(spec: WorkerSpec, queue, parent_pid: int) -> None:
    die_with_parent(parent_pid)  # a killed build leaves no workers behind
    _WORKER["spec"] = spec
    _WORKER["queue"] = queue
    worker_body(spec.body)  # once per worker


def _pool_task(shard: dict, group: dict):
    q = _WORKER["queue"]
    report = None if q is None else q.put
    return shard["index"], build_shard(
        _WORKER["spec"], group, shard["start"], shard["stop"], report
    )


def run_local(spec: WorkerSpec, todo: list, groups: dict, workers: int, on_done, bar) -> None:
    """Run the shard tasks `todo` on `workers` spawned processes (0: in this process) and
    call on_done(index, (arrays, stats)) for each; items done go to `bar.update`."""
    if workers == 0:
        for s in todo:
            on_done(
                s["index"], build_shard(spec, groups[s["group"]], s["start"], s["stop"], bar.update)
            )
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)  # inherited by the spawned workers only
    try:
        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(spec, queue, os.getpid()),
        ) as ex:
            pending = {ex.submit(_pool_task, s, groups[s["group"]]) for s in todo}
            for k, v in saved.items():  # the workers have the environment now
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            try:
                while pending:
                    done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                    _drain(queue, bar)
                    for f in done:
                        on_done(*f.result())
                _drain(queue, bar)
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _drain(queue, bar) -> None:
    import queue as q

    n = 0
    while True:
        try:
            n += queue.get_nowait()
        except q.Empty:
            break
    if n:
        bar.update(n)
