"""`gnochi dataset build --backend ray`: the same shard tasks, on a Ray cluster.

Ray is an optional extra (``pip install 'gnochi[ray]'``) and is imported only here, when this
backend runs. When ``RAY_ADDRESS`` is set, or Ray is already initialised, the build joins that
cluster: every node needs the same gnochi installed. Otherwise it starts a local instance with
``num_cpus=workers``, whose workers get the driver's ``sys.path``. Each task runs
`shard.build_shard` and returns the arrays and stats to the driver, which writes the files.
Workers therefore need no shared file system, and the dataset is bit for bit the one the
local backend makes: the same shards, the same seeds, and single-threaded workers
(`shard.THREAD_ENV`).
"""

from __future__ import annotations

import logging
import os
import sys

from gnochi_core.dataset.shard import THREAD_ENV, build_shard

log = logging.getLogger(__name__)

__all__ = ["run_ray", "import_ray"]

RAY_HELP = "the ray backend needs Ray: pip install 'gnochi[ray]' (or pip install ray)"


def import_ray():
    """The `ray` module, or ImportError naming the extra to install."""
    try:
        import ray
    except ImportError as e:
        raise ImportError(RAY_HELP) from e
    return ray


def _ray_task(spec, shard: dict, group: dict):
    return shard["index"], build_shard(spec, group, shard["start"], shard["stop"])


def run_ray(spec, todo: list, groups: dict, workers: int, on_done, bar) -> None:
    """Run the shard tasks `todo` on Ray and call on_done(index, (arrays, stats)) for each."""
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        env = dict(THREAD_ENV)
        kw = {"log_to_driver": False, "include_dashboard": False}
        if os.environ.get("RAY_ADDRESS"):
            ray.init(runtime_env={"env_vars": env}, **kw)
        else:  # a local instance: workers see the driver's sys.path, as spawned processes do
            paths = [p for p in sys.path if p and os.path.isdir(p)]
            env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
            ray.init(num_cpus=max(workers, 1), runtime_env={"env_vars": env}, **kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(_ray_task)
        spec_ref = ray.put(spec)
        pending = {task.remote(spec_ref, s, groups[s["group"]]): s for s in todo}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                s = pending.pop(ref)
                index, result = ray.get(ref)
                on_done(index, result)
                bar.update(result[1]["attempted"])
                log.debug("ray: shard %d done", s["index"])
    except BaseException:
        for ref in pending:
            ray.cancel(ref)
        raise
    finally:
        if started:
            ray.shutdown()
