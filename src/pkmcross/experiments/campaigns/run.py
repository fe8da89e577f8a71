"""Running a campaign on Dask distributed: chunks of trials as tasks, rows back to the driver.

``distributed.Client(LocalCluster(...))`` by default (one single-threaded worker process per
core), ``distributed.Client(address)`` for a running cluster: the same code. A task is a
chunk of trials, :func:`run_chunk`; each trial is a pure function of (config, cell, trial),
so the same row comes out on any worker and for any chunking. Workers return rows; the
driver (the client) writes each finished chunk as one Parquet file (workers need not share
its filesystem). Interrupting the driver (Ctrl-C) cancels what is running; finished chunks
stay stored and a later run skips them.

A run takes the directory's lock before it reads which trials are stored (so two runs into
one directory never store a trial twice) and before it starts any cluster (so a second run
is refused at once). A ``--scheduler`` address is probed first, bounded in time as a whole
(connection and Dask's handshake), so a port that is not a Dask scheduler is refused with a
message instead of hanging; a cluster left without workers for
:data:`NO_WORKER_TIMEOUT_S` seconds ends the run with a message (what is stored stays).
"""

from __future__ import annotations

import json
import logging
import secrets
import time
from dataclasses import dataclass, field

from pkmcross.core.errors import InputError, PkmcrossError
from pkmcross.experiments.batch import default_workers
from pkmcross.experiments.campaigns.config import CampaignConfig
from pkmcross.experiments.campaigns.store import CampaignStore, StoreError, _now, arrow_schema
from pkmcross.experiments.campaigns.trial import (columns, context_for, metric_units,
                                                  parse_trial_id, run_trial, trial_id)

__all__ = ["run_chunk", "plan", "execute", "run_campaign", "Plan", "CampaignError",
           "check_scheduler", "check_workers", "max_workers", "probe_scheduler",
           "CONNECT_TIMEOUT_S", "NO_WORKER_TIMEOUT_S", "WORKERS_PER_CORE"]

#: seconds allowed for connecting to a ``--scheduler`` and reading its handshake (as a whole)
CONNECT_TIMEOUT_S = 10.0
#: seconds a run waits while its cluster has no worker before it fails (stored chunks stay):
#: an external cluster whose workers are still starting, or being replaced, has this long.
NO_WORKER_TIMEOUT_S = 60.0
#: at most this many LocalCluster worker processes per core. A trial is single-threaded
#: and CPU-bound: one process per core (the default) is the fastest; a second per core
#: still overlaps the driver's Parquet writes and a worker's start-up, beyond that every
#: process only adds ~150 MB and start-up time (1000 asked on 2 cores made 130 processes
#: climbing in memory before any trial ran).
WORKERS_PER_CORE = 2


class CampaignError(PkmcrossError, RuntimeError):
    """A campaign that could not be carried out (a worker or cluster failure)."""


_CONFIGS: dict = {}


def _config(d: dict, h: str) -> CampaignConfig:
    if h not in _CONFIGS:
        if len(_CONFIGS) > 4:
            _CONFIGS.clear()
        cfg = CampaignConfig.from_dict(d)
        if cfg.config_hash != h:
            raise CampaignError(f"the worker reads another configuration (hash "
                                f"{cfg.config_hash[:10]} ≠ {h[:10]}): a different pkmcross "
                                "version on the worker?")
        _CONFIGS[h] = cfg
    return _CONFIGS[h]


def run_chunk(config: dict, config_hash: str, ids: list) -> list:
    """The rows of trials ``ids`` (trial ids) of the campaign ``config`` (normalised form);
    run on a worker. The reference is tabulated once per worker and rate and reused by every
    trial of the chunk."""
    cfg = _config(config, config_hash)
    ctx = context_for(cfg)
    return [run_trial(cfg, *parse_trial_id(t), ctx=ctx) for t in ids]


@dataclass
class Plan:
    """What a run will do, checked before anything is started or written."""

    cfg: CampaignConfig
    store: CampaignStore
    meta: dict | None            # the stored description (None: a new campaign)
    stored: set
    pending: list                # trial ids to run now, in order
    chunks: list                 # lists of trial ids
    n_duplicates: int = 0
    toml_text: str | None = None
    source: str | None = None
    schema: object = field(default=None, repr=False)
    resume: bool = False
    limit: int | None = None


_SCHEMAS: dict = {}


def _schema(cfg: CampaignConfig):
    """The Arrow schema of ``cfg``'s rows, made once per process and configuration hash (the
    columns follow from the hashed configuration alone: its factors and case). Its model
    and reference come from :func:`context_for`, which the report of the same process then
    reuses. Its metadata records the unit of each metric column (``metric_units``, JSON):
    the names carry none."""
    h = cfg.config_hash
    if h not in _SCHEMAS:
        if len(_SCHEMAS) > 4:
            _SCHEMAS.clear()
        ctx = context_for(cfg)
        _SCHEMAS[h] = arrow_schema(columns(cfg, ctx),
                                   {"campaign_id": cfg.campaign_id, "config_hash": h,
                                    "metric_units": json.dumps(metric_units(ctx),
                                                               ensure_ascii=False)})
    return _SCHEMAS[h]


def plan(cfg: CampaignConfig, out, *, resume: bool = False, limit: int | None = None,
         toml_text: str | None = None, source: str | None = None, store=None) -> Plan:
    """Check ``out`` against ``cfg`` and list the chunks to run. Raises
    :class:`~pkmcross.experiments.campaigns.store.StoreError` (a ``ValueError``) naming the problem;
    writes nothing. :func:`execute` plans again under the directory's lock (what another
    run stored in between is skipped)."""
    return _plan(cfg, out, resume=resume, limit=limit, toml_text=toml_text, source=source,
                 store=store, schema=None)


def _plan(cfg, out, *, resume, limit, toml_text, source, store, schema) -> Plan:
    store = CampaignStore(out) if store is None else store
    meta = store.check_new_or_same(cfg, resume=resume)
    ids = store.stored_ids() if meta is not None else []
    stored = set(ids)
    pending = [trial_id(c, t) for c in range(cfg.n_cells) for t in range(cfg.trials_per_cell)
               if trial_id(c, t) not in stored]
    if limit is not None:
        pending = pending[:limit]
    k = cfg.chunk_size
    chunks = [pending[i:i + k] for i in range(0, len(pending), k)]
    schema = _schema(cfg) if schema is None else schema
    return Plan(cfg, store, meta, stored, pending, chunks, len(ids) - len(stored), toml_text,
                source, schema, resume, limit)


def _replan(p: Plan) -> Plan:
    """``p`` planned again from what is stored now (called under the lock); its schema is
    kept (the same configuration has the same columns)."""
    return _plan(p.cfg, p.store.path, resume=p.resume, limit=p.limit, toml_text=p.toml_text,
                 source=p.source, store=p.store, schema=p.schema)


def max_workers() -> int:
    """The largest ``--workers`` accepted: :data:`WORKERS_PER_CORE` per core available."""
    return WORKERS_PER_CORE * default_workers()


def check_workers(n) -> int:
    """``n`` LocalCluster workers if in [1, :func:`max_workers`], else ValueError."""
    hi = max_workers()
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= hi:
        raise InputError(f"--workers must be an integer from 1 to at most {hi} "
                        f"({WORKERS_PER_CORE} per core, {default_workers()} core(s) here: "
                        f"trials are CPU-bound, more processes only cost memory), got {n}")
    return n


def check_scheduler(address: str) -> str:
    """``tcp://HOST:PORT`` (or ``tls://``, ``ws://``…) checked for shape and port range;
    ValueError else."""
    import re
    m = re.fullmatch(r"(tcp|tls|ws|wss|inproc|ucx)://[^\s/:]+(?::(\d{1,5}))?", address or "")
    if not m:
        raise InputError(f"--scheduler must be an address like tcp://HOST:PORT, got "
                        f"{address!r}")
    if m.group(2) is not None and not 1 <= int(m.group(2)) <= 65535:
        raise InputError(f"--scheduler {address}: port {int(m.group(2))} is outside 1–65535")
    return address


#: a Dask handshake is a few hundred bytes; a first message claiming more is not Dask's
_MAX_HANDSHAKE = 1 << 20


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Refuse (:class:`StoreError`, a ValueError) an address where no Dask scheduler answers
    within ``timeout`` s (default :data:`CONNECT_TIMEOUT_S`): the connection *and* the
    scheduler's handshake are bounded together. For ``tcp://`` the handshake is read with a
    plain socket and checked before any of it is allocated, so a peer writing other bytes
    is named "not a Dask scheduler" (Dask itself would try to allocate what the first 8
    bytes claim). Other schemes are probed with Dask's own connect under the same bound."""
    import socket
    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    check_scheduler(address)
    scheme, rest = address.split("://", 1)
    if scheme != "tcp":
        return _probe_with_dask(address, timeout)
    host, _, port = rest.rpartition(":") if ":" in rest else (rest, "", "8786")
    host = host.strip("[]")
    where = f"--scheduler {address}"
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout)
    except ConnectionRefusedError:
        raise StoreError(f"{where}: connection refused (nothing listens on port {port} of "
                         f"{host}); start a scheduler there (`dask scheduler`) or check the "
                         "address") from None
    except socket.gaierror as e:
        raise StoreError(f"{where}: unknown host {host!r} ({e.strerror})") from None
    except (TimeoutError, socket.timeout):
        raise StoreError(f"{where}: no answer to the connection within {timeout:g} s "
                         "(firewalled, or no such machine?)") from None
    except OSError as e:
        raise StoreError(f"{where}: cannot connect ({e.strerror or e})") from None
    not_dask = f"{where}: not a Dask scheduler"
    try:
        def read(n):
            buf = b""
            while len(buf) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                sock.settimeout(left)
                part = sock.recv(n - len(buf))
                if not part:
                    raise EOFError
                buf += part
            return buf
        try:
            size = int.from_bytes(read(8), "little")
            if not 16 <= size <= _MAX_HANDSHAKE:
                raise InputError(f"its first message claims {size} bytes")
            body = read(size)
            from distributed.protocol import loads
            from distributed.protocol.utils import unpack_frames
            hello = loads(unpack_frames(body))
            if not isinstance(hello, dict) or "pickle-protocol" not in hello:
                raise InputError("its first message is not a Dask handshake")
        except (TimeoutError, socket.timeout):
            raise StoreError(f"{not_dask}: it accepted the connection but sent no Dask "
                             f"handshake within {timeout:g} s (a web server, e.g. the "
                             "dashboard's port, or another service?)") from None
        except EOFError:
            raise StoreError(f"{not_dask}: it closed the connection without a Dask "
                             "handshake") from None
        except (OSError, MemoryError) as e:
            raise StoreError(f"{not_dask} ({e})") from None
        except Exception as e:  # noqa: BLE001 - any decoding failure means "not Dask"
            raise StoreError(f"{not_dask}: it answered with bytes that are not Dask's "
                             f"protocol ({' '.join(str(e).split())[:120]})") from None
    finally:
        sock.close()


def _probe_with_dask(address, timeout):
    """Dask's connect (connection and handshake) in a fresh event loop, bounded as a whole."""
    import asyncio
    import concurrent.futures

    async def go():
        from distributed.comm import connect
        comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout)
        await comm.close()

    with concurrent.futures.ThreadPoolExecutor(1) as ex:
        fut = ex.submit(asyncio.run, go())
        try:
            fut.result(timeout + 5)
        except (asyncio.TimeoutError, TimeoutError, concurrent.futures.TimeoutError):
            raise StoreError(f"--scheduler {address}: not a Dask scheduler: no Dask handshake "
                             f"within {timeout:g} s") from None
        except MemoryError:
            raise StoreError(f"--scheduler {address}: not a Dask scheduler: it answered with "
                             "bytes that are not Dask's protocol") from None
        except OSError as e:
            raise StoreError(f"--scheduler {address}: cannot connect "
                             f"({' '.join(str(e).split())})") from None


def _children() -> set:
    import multiprocessing
    return set(multiprocessing.active_children())


def _kill_processes(procs, grace=3.0):
    """Terminate the processes ``procs`` (multiprocessing), SIGKILL those still alive after
    ``grace`` s."""
    for pr in procs:
        try:
            pr.terminate()
        except Exception:
            pass
    deadline = time.monotonic() + grace
    for pr in procs:
        try:
            pr.join(max(0.0, deadline - time.monotonic()))
            if pr.is_alive():
                pr.kill()
                pr.join(2)
        except Exception:
            pass


def _abandon_cluster(cluster, before):
    """A LocalCluster whose start was interrupted: its worker processes killed, and it is
    left out of distributed's exit hook (which would try to close it, and fail)."""
    from distributed.deploy.spec import SpecCluster
    SpecCluster._instances.discard(cluster)
    try:                     # its event loop first: no nanny reacts (and logs) to the kills
        cluster._loop_runner.stop(timeout=2)
    except BaseException:
        pass
    _kill_processes(_children() - before)


def _open_client(workers, scheduler, timeout=None):
    from distributed import Client, LocalCluster
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    if scheduler:
        try:
            return Client(scheduler, timeout=timeout), None, set()
        except (OSError, TimeoutError) as e:
            raise StoreError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    from distributed.deploy.spec import SpecCluster
    n = default_workers() if workers is None else int(workers)
    # The worker processes inherit an ignored SIGINT (kept across exec, and then left alone
    # by Python and asyncio): Ctrl-C at a terminal reaches the whole process group, and
    # only the driver should act on it (it cancels the tasks and closes the cluster). So
    # Ctrl-C is ignored while the workers start (a few seconds); SIGTERM is not.
    import signal
    import threading
    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    known, before = set(SpecCluster._instances), _children()
    try:
        # no dashboard; the scheduler's HTTP server (metrics) on a free port, not 8787,
        # which another cluster may hold (a warning then)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               scheduler_kwargs={"dashboard_address": ":0"})
    except BaseException:
        for c in set(SpecCluster._instances) - known:
            _abandon_cluster(c, before)
        raise
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    try:
        return Client(cluster), cluster, before
    except BaseException:
        _close(None, cluster, before)
        raise


def execute(p: Plan, *, client=None, workers: int | None = None, scheduler: str | None = None,
            progress=None, where: str = "", on_start=None, connect_timeout: float | None = None,
            no_worker_timeout: float | None = None) -> dict:
    """Run the chunks of plan ``p`` and store each as it finishes.

    ``client``: a ``distributed.Client`` to use (else one is made: for ``scheduler``, or on
    an embedded ``LocalCluster`` of ``workers`` processes). In order: a ``scheduler`` is
    probed (:func:`probe_scheduler`, ``connect_timeout`` s), the directory is locked
    (a second run is refused here, before any cluster starts), ``p`` is planned again from
    what is stored now, ``on_start(plan, n)`` is called (``n``: runs found killed, see
    :func:`reconcile_runs`), the cluster is started. A run whose
    cluster has no worker for ``no_worker_timeout`` s (default :data:`NO_WORKER_TIMEOUT_S`)
    fails with :class:`CampaignError`. ``progress(done, total, elapsed_s)`` after each
    chunk. Returns a summary dict (trials run, stored, wall time). KeyboardInterrupt cancels
    the tasks still running (finished chunks stay stored) and is raised again."""
    cfg, store = p.cfg, p.store
    t0 = time.perf_counter()
    where = where or ("client" if client is not None else
                      f"scheduler {scheduler}" if scheduler else f"LocalCluster({workers})")
    if workers is not None:
        check_workers(workers)
    if p.chunks and client is None and scheduler:   # a refused address writes nothing
        probe_scheduler(scheduler, connect_timeout)
    created = not store.path.exists()
    took_lock = not store.locked
    if took_lock:
        store.lock()
    own = None
    try:
        p = _replan(p)
        n_dead = reconcile_runs(store, p.meta, len(p.stored))
        if on_start:
            on_start(p, n_dead)
        if p.chunks and client is None:
            own = _open_client(workers, scheduler, connect_timeout)
            client = own[0]
        run = _execute(p, client, progress, where, t0, no_worker_timeout)
    except BaseException:
        try:
            if created and not any(store.path.iterdir()):
                store.path.rmdir()                  # nothing was stored: leave no trace
        except OSError:
            pass
        raise
    finally:
        try:
            if own is not None:
                _close(*own)
        finally:
            if took_lock:
                store.unlock()
    n_stored = len(store.stored_ids())
    return {"campaign_id": cfg.campaign_id, "trials_run": run["trials_run"],
            "trials_stored": n_stored, "trials_total": cfg.n_trials,
            "wall_s": run["wall_s"]}


def reconcile_runs(store, meta, n_stored: int) -> int:
    """Runs that ``campaign.json`` still says are "running" while the caller holds the
    directory's lock ended without recording it (killed): marked "interrupted" with the
    trial count from the store, written back. Returns how many."""
    if not meta:
        return 0
    dead = [r for r in meta.get("runs", []) if r.get("status") == "running"]
    for r in dead:
        before = r.get("trials_stored_before")
        r.update(status="interrupted", trials_stored=n_stored,
                 error="ended without recording its end (killed?); the stored count is "
                 "taken from the store")
        if before is not None and r is meta["runs"][-1]:
            r["trials_run"] = max(int(r.get("trials_run") or 0), n_stored - int(before))
    if dead:
        store.write_meta(meta)
    return len(dead)


def _execute(p, client, progress, where, t0, no_worker_timeout=None) -> dict:
    cfg, store = p.cfg, p.store
    meta = None
    n_before = len(p.stored)
    run = {"started": _now(), "finished": None, "status": "running", "where": where,
           "trials_requested": len(p.pending), "trials_run": 0,
           "trials_stored_before": n_before, "trials_stored": n_before, "wall_s": None}
    try:
        store.clean_partial()
        meta = p.meta or store.new_meta(cfg, p.toml_text, p.source)
        if p.meta:                          # non-semantic fields (description...) as now
            meta["config"] = cfg.to_dict()
            if p.toml_text is not None:
                meta["toml"], meta["source"] = p.toml_text, p.source
        meta.setdefault("runs", []).append(run)
        store.write_meta(meta)
        done = 0
        if progress:
            progress(0, len(p.pending), 0.0)
        if p.chunks:
            done = _submit_all(client, p, progress, t0, run, store, meta,
                               NO_WORKER_TIMEOUT_S if no_worker_timeout is None
                               else float(no_worker_timeout))
        run.update(status="complete", finished=_now(), wall_s=time.perf_counter() - t0,
                   trials_run=done, trials_stored=n_before + done)
        store.write_meta(meta)
    except BaseException as e:
        run.update(status="interrupted" if isinstance(e, KeyboardInterrupt) else "failed",
                   finished=_now(), wall_s=time.perf_counter() - t0,
                   trials_stored=n_before + run["trials_run"],
                   error=f"{type(e).__name__}: {e}".splitlines()[0])
        if meta is not None:
            try:
                store.write_meta(meta)
            except Exception:
                pass
        raise
    return run


class _ShutdownNoise(logging.Filter):
    """Drops what a worker logs when its heartbeat meets the scheduler closing (a
    CommClosedError, expected while the cluster closes); every other record passes."""

    def filter(self, record):
        if not record.getMessage().startswith("Failed to communicate with scheduler during "
                                              "heartbeat"):
            return True
        exc = record.exc_info[1] if record.exc_info else None
        from distributed.comm.core import CommClosedError
        return not isinstance(exc, CommClosedError)


_NOISE = _ShutdownNoise()


def _quiet_shutdown_logs(on: bool = True):
    """Install (``on``) or remove the :class:`_ShutdownNoise` filter on distributed's
    worker logger in this process (run on each worker just before its cluster closes)."""
    lg = logging.getLogger("distributed.worker")
    if on:
        lg.addFilter(_NOISE)
    else:
        lg.removeFilter(_NOISE)


def _close(client, cluster, before=None):
    """Close our own client, then its cluster (workers told first not to report the
    heartbeats that meet the closing scheduler); worker processes still alive after it
    are ended."""
    if client is not None:
        try:
            if cluster is not None:          # our own workers only
                client.run(_quiet_shutdown_logs, on_error="ignore")
        except BaseException:
            pass
        try:
            client.close(timeout=10)
        except BaseException:
            pass
    if cluster is not None:
        procs = _children() - (before or set())
        try:
            cluster.close(timeout=10)
        except BaseException:
            pass
        _kill_processes([pr for pr in procs if pr.is_alive()], grace=2.0)


def _n_workers(client) -> int | None:
    """Workers that can still run a chunk: a worker retiring (``closing_gracefully``, e.g.
    after ``cluster.scale(0)``) takes no new task and may wait there for as long as it holds
    results, so it does not count."""
    try:
        info = client.scheduler_info(n_workers=-1)
        workers = info.get("workers")
        if workers is None:
            return int(info["n_workers"])
        return sum(1 for w in workers.values()
                   if w.get("status", "running") in ("running", "paused"))
    except Exception:
        return None


class _WorkerWatch:
    """Ends a run whose cluster has had no worker for ``timeout`` s: :meth:`check` raises
    :class:`CampaignError` (with the count ``stored()`` of trials kept) once that is so."""

    def __init__(self, client, timeout, stored, total):
        self.client, self.timeout, self.stored, self.total = client, timeout, stored, total
        self.idle_since = None

    def check(self):
        now = time.monotonic()
        if _n_workers(self.client) != 0:
            self.idle_since = None
            return
        self.idle_since = now if self.idle_since is None else self.idle_since
        if now - self.idle_since >= self.timeout:
            raise CampaignError(
                f"the cluster has had no worker for {self.timeout:g} s ({self.stored()}/"
                f"{self.total} trials stored, kept); start workers and run the same command "
                "again to continue (or wait longer: --no-worker-timeout)")


def _result(fut, watch):
    """``fut.result()``, but not forever: a finished chunk whose result was on a worker that
    left (the last one) is recomputed elsewhere — and with no worker, never (``watch``)."""
    while True:
        try:
            return fut.result(timeout=min(1.0, watch.timeout / 4))
        except TimeoutError:
            pass
        except Exception as e:               # distributed's own TimeoutError on old versions
            if "Timeout" not in type(e).__name__:
                raise
        watch.check()


def _submit_all(client, p, progress, t0, run, store, meta, no_worker_timeout) -> int:
    from distributed import as_completed
    cfg = p.cfg
    d, h = cfg.to_dict(), cfg.config_hash
    token = secrets.token_hex(4)
    futures = [client.submit(run_chunk, d, h, ids, key=f"pkmcross-{cfg.campaign_id}-{ids[0]}-"
                             f"{token}", pure=False, retries=1) for ids in p.chunks]
    total, done, left = len(p.pending), 0, len(futures)
    n_before = run.get("trials_stored_before", 0)
    last_meta = time.perf_counter()
    next_check = 0.0
    watch = _WorkerWatch(client, no_worker_timeout, lambda: n_before + done, cfg.n_trials)
    try:
        ac = as_completed(futures)
        while left:
            batch = ac.next_batch(block=False)
            if not batch:
                now = time.monotonic()
                if now >= next_check:
                    next_check = now + min(1.0, no_worker_timeout / 4)
                    watch.check()
                time.sleep(0.02)
                continue
            for fut in batch:
                left -= 1
                if fut.status == "error":
                    exc = fut.exception()
                    raise CampaignError(f"a chunk failed on a worker: {type(exc).__name__}: "
                                        f"{exc}")
                rows = _result(fut, watch)
                fut.release()
                store.write_chunk(rows, p.schema)
                done += len(rows)
                run["trials_run"], run["trials_stored"] = done, n_before + done
                if time.perf_counter() - last_meta > 5:
                    store.write_meta(meta)
                    last_meta = time.perf_counter()
                if progress:
                    progress(done, total, time.perf_counter() - t0)
    except BaseException:
        try:
            client.cancel([f for f in futures if not f.done()], force=True)
        except Exception:
            pass
        raise
    return done


def run_campaign(cfg: CampaignConfig, out, *, client=None, workers=None, scheduler=None,
                 resume=False, limit=None, progress=None, toml_text=None, source=None,
                 connect_timeout=None, no_worker_timeout=None) -> dict:
    """:func:`plan` then :func:`execute` (see both)."""
    return execute(plan(cfg, out, resume=resume, limit=limit, toml_text=toml_text,
                        source=source), client=client, workers=workers, scheduler=scheduler,
                   progress=progress, connect_timeout=connect_timeout,
                   no_worker_timeout=no_worker_timeout)
