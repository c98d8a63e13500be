"""Running the chunks of a sweep: serially, on a local process pool, or on Dask distributed
(a local cluster, or an existing scheduler), with an optional checkpoint folder from which
an interrupted sweep resumes at its last completed chunk.

Every chunk is a pure function of its payload (its random stream is keyed by the seed and
the chunk's index, ``fsrsim.montecarlo.draws``), so the results are the same whatever runs
them and in whatever order they finish; the caller assembles them by key.

Checkpoint folder: ``manifest.json`` (the run's key: a hash of everything the results
depend on) and one ``.npz`` per completed chunk, each written to a temporary name and
renamed, so a chunk on disk is always whole. A folder from another run is refused.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from .config import ConfigError

BACKENDS = ("processes", "dask")


def code_hash() -> str:
    """sha256 of the fsrsim package's sources (a checkpoint from other code is not reused)."""
    import fsrsim

    h = hashlib.sha256(fsrsim.__version__.encode())
    for p in sorted(Path(fsrsim.__file__).parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def scenario_key(sc) -> dict:
    """What a scenario's results depend on: its resolved content, not where it was read
    from or how the overrides were spelt."""
    d = sc.resolved()
    for k in ("source", "overrides"):
        d.pop(k, None)
    return d


def run_key(obj) -> str:
    """sha256 of a JSON-able description of the run and of the code that computes it."""
    return hashlib.sha256(json.dumps(dict(run=obj, code=code_hash()), sort_keys=True,
                                     default=str).encode()).hexdigest()


class Checkpoint:
    """Completed chunks of one run on disk (see the module docstring)."""

    def __init__(self, folder, key, encode, decode):
        self.folder = Path(folder)
        self.key = key
        self.encode, self.decode = encode, decode
        man = self.folder / "manifest.json"
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"--checkpoint {self.folder}: exists and is not a folder")
        if man.exists():
            try:
                found = json.loads(man.read_text()).get("run_key")
            except (OSError, ValueError):
                found = None
            if found != key:
                raise ConfigError(f"--checkpoint {self.folder}: holds the chunks of a different "
                                  "run (scenario, seed, trials, methods or model differ); use "
                                  "another folder or delete it")
        elif self.folder.exists() and any(self.folder.iterdir()):
            raise ConfigError(f"--checkpoint {self.folder}: a folder that is not a checkpoint "
                              "(no manifest.json) and not empty")
        else:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                tmp = man.with_suffix(".partial")
                tmp.write_text(json.dumps({"run_key": key, "format": "fsrsim checkpoint 1"}))
                os.replace(tmp, man)
            except OSError as exc:
                raise ConfigError(f"--checkpoint {self.folder}: cannot write the checkpoint "
                                  f"here ({exc})") from None

    def _path(self, k):
        return self.folder / ("chunk_" + "_".join(str(int(x)) for x in k) + ".npz")

    def load(self, k):
        p = self._path(k)
        if not p.exists():
            return None
        try:
            with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                return self.decode({n: z[n] for n in z.files})
        except Exception:  # noqa: BLE001 - truncated, not a zip, missing arrays: all the same
            return None  # unreadable: run the chunk again

    def save(self, k, result):
        p = self._path(k)
        tmp = p.with_name(p.stem + ".partial.npz")
        np.savez(tmp, **self.encode(result))
        os.replace(tmp, p)

    def remove(self):
        """Delete the manifest and the chunks (nothing else), then the folder if empty."""
        for p in list(self.folder.glob("chunk_*.npz")) + [self.folder / "manifest.json"]:
            p.unlink(missing_ok=True)
        try:
            self.folder.rmdir()
        except OSError:
            pass  # something else is in it: leave it


def progress_bar(total, desc, unit="chunk", enabled=True, initial=0):
    """The stages' progress bar on stderr (tqdm; shown after 2 s, a no-op when disabled)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                delay=2.0, disable=not enabled, leave=False)


def run_tasks(fn, tasks, backend="processes", workers=0, scheduler=None, checkpoint=None,
              progress=True, desc="chunks", serial=False, unit="chunk",
              parallel_kernels=True):
    """Results {key: fn(payload)} of tasks [(key, payload)].

    backend: 'processes' (a local pool of ``workers`` processes; serial when ``serial`` or one
    worker) or 'dask' (``scheduler`` an address such as 'tcp://host:8786', else a local
    cluster of ``workers`` single-threaded processes). checkpoint: a ``Checkpoint`` or None.
    parallel_kernels: whether fn may run a numba parallel kernel (the pool's start method
    then follows `pool_context`); False: fn runs none, and the pool always forks.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: expected one of {', '.join(BACKENDS)}, found {backend!r}")
    results = {}
    todo = []
    for k, payload in tasks:
        r = checkpoint.load(k) if checkpoint is not None else None
        if r is None:
            todo.append((k, payload))
        else:
            results[k] = r
    bar = progress_bar(len(tasks), desc, unit, enabled=progress, initial=len(results))

    def done(k, r):
        results[k] = r
        if checkpoint is not None:
            checkpoint.save(k, r)
        bar.update()

    n_workers = workers or os.cpu_count() or 1
    try:
        if backend == "dask":
            _run_dask(fn, todo, n_workers, scheduler, done)
        elif serial or n_workers == 1 or len(todo) <= 1:
            for k, payload in todo:
                done(k, fn(payload))
        else:
            ex = cf.ProcessPoolExecutor(max_workers=min(n_workers, len(todo)),
                                        mp_context=pool_context(parallel_kernels),
                                        initializer=_worker_init)
            try:
                futs = {ex.submit(fn, p): k for k, p in todo}
                for fut in cf.as_completed(futs):
                    done(futs[fut], fut.result())
            except BaseException:
                stop_pool(ex)
                raise
            ex.shutdown()
    finally:
        bar.close()
    return results


def numba_threads_live() -> bool:
    """Whether a numba parallel kernel has run in this process on a threading layer that a
    fork does not survive (GNU OpenMP, workqueue; TBB does)."""
    nb = sys.modules.get("numba")
    if nb is None:
        return False
    try:
        return nb.threading_layer() != "tbb"
    except ValueError:  # no parallel kernel has run: no layer started
        return False


def pool_context(parallel_kernels=True):
    """The start method of a local pool. 'fork' (workers start at once, sharing the
    parent's imports and compiled kernels) unless a numba parallel kernel has run here and
    the workers may run one (parallel_kernels): a forked worker that runs a parallel kernel
    while the parent's OpenMP threads are alive is killed ("fork() called from a process
    already using GNU OpenMP"), so its workers come from a fresh 'forkserver' instead (a
    script that starts such a pool needs the ``if __name__ == "__main__":`` guard)."""
    import multiprocessing as mp

    if not sys.platform.startswith("linux"):
        return None  # the platform's default (spawn on macOS and Windows)
    if not (parallel_kernels and numba_threads_live()):
        return mp.get_context("fork")
    ctx = mp.get_context("forkserver")
    # its workers are forked from a server that imported these once (not per worker)
    ctx.set_forkserver_preload(["fsrsim.detection", "fsrsim.montecarlo", "pipeline.detect",
                                "pipeline.montecarlo"])
    return ctx


def _worker_init():
    """A pool worker ends on SIGTERM (`stop_pool`), whatever handler it was forked with."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def stop_pool(ex):
    """End a process pool now: its queued tasks cancelled and its workers terminated (a
    ``with`` block's exit would wait for every queued task: an interrupted or failed run
    left its workers computing, and `kill` of the command left them running for good)."""
    procs = list((getattr(ex, "_processes", None) or {}).values())
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


def _run_dask(fn, todo, n_workers, scheduler, done):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - distributed is a dependency
        raise ConfigError("--backend dask: dask.distributed is not installed "
                          "(pip install 'dask[distributed]')") from None
    cluster = None
    quiet = _QuietDask(enabled=not scheduler)  # (an external scheduler's logs are the user's)
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="5s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        else:
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=50)
            client = Client(cluster)
        with client:
            keys = [k for k, _ in todo]
            futs = client.map(fn, [p for _, p in todo], pure=False)
            index = {f.key: k for f, k in zip(futs, keys)}
            for fut, r in as_completed(futs, with_results=True):
                done(index[fut.key], r)
    finally:
        if cluster is not None:
            cluster.close()
        quiet.restore()


class _QuietDask:
    """Dask's loggers in this process held at CRITICAL until `restore` (a local cluster's
    scheduler runs here, and its INFO lines, about 30 a run with a traceback when the
    workers close, went to stderr whatever ``silence_logs`` said: its loggers have levels
    of their own). The local cluster's workers log at CRITICAL only (``silence_logs=50``):
    on a loaded machine a worker's last heartbeat, as the scheduler closed, had printed an
    ERROR with a traceback after a successful run (session 18). A task's own failure is
    not lost: it is raised here, through its future."""

    def __init__(self, enabled=True):
        import logging

        self.saved = {}
        if not enabled:
            return
        names = ["distributed"] + [n for n in logging.root.manager.loggerDict
                                   if n.startswith("distributed.")]
        for n in names:
            lg = logging.getLogger(n)
            self.saved[n] = lg.level
            lg.setLevel(logging.CRITICAL)

    def restore(self):
        import logging

        for n, level in self.saved.items():
            logging.getLogger(n).setLevel(level)
