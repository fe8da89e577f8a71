"""``pkmcross campaign``: robustness campaigns declared in TOML, run on Dask, stored in Parquet.

``pkmcross campaign run CONFIG.toml --out DIR [--workers N | --scheduler ADDRESS] [--resume]
[--limit N]``, ``pkmcross campaign report DIR`` and ``pkmcross campaign replay DIR TRIAL_ID``.
Every flag and the configuration are checked before any work; a refusal prints one line and
exits 2; Ctrl-C exits 130 keeping the finished chunks. Also runnable as
``python -m pkmcross.cli.campaign run ...``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from pkmcross.cli.common import UsageError
from pkmcross.core.errors import PkmcrossError

__all__ = ["add_parser", "cmd_run", "cmd_report", "cmd_replay", "main", "CampaignProgress"]

_RUN_HELP = (
    "Runs the trials of the campaign CONFIG.toml (see campaigns/*.toml and "
    "pkmcross.experiments.campaigns.config for the schema) and writes to DIR: campaign.json (the "
    "normalised configuration, its hash, the campaign id and a log of the runs), "
    "trials/part-*.parquet (one file per finished chunk of trials, one row per trial: ids, "
    "seed, every factor value, the drawn errors, status and metrics), then the report "
    "(summary.md and PNG figures, as `pkmcross campaign report`). Trials run as chunks on an "
    "embedded Dask LocalCluster (one single-threaded worker process per core, or --workers N) "
    "or on a running cluster (--scheduler tcp://HOST:PORT). The same command again, or "
    "--resume, runs only the trials not stored yet; a changed configuration is refused in the "
    "same DIR (its description is not part of it). DIR is locked before its stored trials "
    "are read, so a second run into it is refused at once; --scheduler is checked before "
    "anything is written (connection and Dask handshake within --connect-timeout). "
    "Progress (trials done, rate, ETA) goes to stderr, the summary to stdout. Exit status "
    "0 when the run ends (whatever the success rate), 1 if a worker or the cluster failed "
    "(or the cluster had no worker for --no-worker-timeout s), 2 if an input is refused "
    "(nothing is written), 130 if interrupted, 143 on SIGTERM (finished chunks are kept; "
    "Ctrl-C is ignored during the few seconds the LocalCluster's workers start, SIGTERM "
    "is not).")


def add_parser(sub):
    """Register ``campaign`` (with ``run``, ``report``, ``replay``) on ``sub``."""
    p = sub.add_parser("campaign", help="robustness campaigns: run (Dask), report, replay",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    csub = p.add_subparsers(dest="campaign_command", required=True, metavar="ACTION")
    r = csub.add_parser("run", help="run (or resume) a campaign", description=_RUN_HELP)
    r.add_argument("config", metavar="CONFIG.toml", help="the campaign file")
    r.add_argument("--out", required=True, metavar="DIR",
                   help="campaign directory: new, empty, or holding this same campaign (then "
                   "the stored trials are skipped)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the embedded LocalCluster, from 1 to 2 per core "
                   "(default: one per core)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster at ADDRESS (tcp://HOST:PORT); its workers "
                   "need pkmcross installed")
    r.add_argument("--connect-timeout", type=float, default=None, metavar="S",
                   help="seconds for reaching the --scheduler and reading its handshake, "
                   "in (0, 3600] (default 10)")
    r.add_argument("--no-worker-timeout", type=float, default=None, metavar="S",
                   help="fail the run when its cluster has had no worker for S seconds, in "
                   "(0, 86400] (default 60); the stored chunks are kept")
    r.add_argument("--resume", action="store_true",
                   help="require DIR to hold this campaign already (the same command without "
                   "--resume also resumes)")
    r.add_argument("--limit", type=int, default=None, metavar="N",
                   help="run at most N of the trials not stored yet, >= 1")
    r.add_argument("--heatmap", nargs=2, default=None, metavar=("X", "Y"),
                   help="factors (column names) of the report's heatmaps (default: the first "
                   "two gridded factors)")
    r.set_defaults(func=cmd_run)
    q = csub.add_parser("report", help="write the report of a campaign directory",
                        description="Reads DIR/trials and writes into DIR: summary.md (success "
                        "rate per cell with Wilson 95 % intervals, factors associated with "
                        "failure, the worst trials with their replay commands), "
                        "success_heatmap.png and peak_tau_heatmap.png (two factors), "
                        "hist_peak_tau.png and hist_peak_error.png. Exit 0, 2 if DIR is "
                        "refused.")
    q.add_argument("dir", metavar="DIR", help="a campaign directory")
    q.add_argument("--heatmap", nargs=2, default=None, metavar=("X", "Y"),
                   help="factors (column names) of the heatmaps (default: the first two "
                   "gridded factors)")
    q.set_defaults(func=cmd_report)
    s = csub.add_parser("replay", help="re-simulate one stored trial and check it",
                        description="Re-simulates trial TRIAL_ID of the campaign in DIR from "
                        "its configuration, cell and trial index, writes "
                        "<TRIAL_ID>_fig5.png (efforts, σ, joint errors) and "
                        "<TRIAL_ID>_timeseries.csv into --out (default DIR/replay), and "
                        "compares every stored value with the replayed one (exactly). Exit 0 "
                        "if they are equal, 1 if any differs, 2 if an input is refused.")
    s.add_argument("dir", metavar="DIR", help="a campaign directory")
    s.add_argument("trial_id", metavar="TRIAL_ID", help="e.g. c000-t0017")
    s.add_argument("--out", default=None, metavar="OUT",
                   help="where the figure and CSV go (default DIR/replay)")
    s.set_defaults(func=cmd_replay)
    return p


# --------------------------------------------------------------------------- progress

class CampaignProgress:
    """``progress(done, total, elapsed_s)`` drawing ``[####....] 412/1000 trials  35.2/s
    ETA 17 s`` on stderr (redrawn in place on a terminal, a line every 10 % or 15 s
    otherwise)."""

    def __init__(self, stream=None, width=30):
        self.stream = sys.stderr if stream is None else stream
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.width = width
        self._last_pct, self._last_t = -1, 0.0

    def __call__(self, done, total, elapsed):
        frac = done / total if total else 1.0
        pct = int(frac * 100)
        now = time.perf_counter()
        if not self.tty and done and done < total and pct // 10 == self._last_pct // 10 \
                and now - self._last_t < 15:
            return
        self._last_pct, self._last_t = pct, now
        rate = done / elapsed if elapsed > 0 and done else 0.0
        eta = f"ETA {(total - done) / rate:.0f} s" if rate and done < total else \
            ("done" if done >= total else "ETA –")
        fill = int(frac * self.width)
        line = (f"  campaign [{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} trials "
                f"{rate:.1f}/s {elapsed:.0f} s {eta}")
        end = "\n" if done >= total or not self.tty else "\r"
        self.stream.write(line + ("\x1b[K" if self.tty else "") + end)
        self.stream.flush()


# --------------------------------------------------------------------------- commands

def _check_run_flags(args):
    from pkmcross.cli.common import real
    from pkmcross.experiments.campaigns.run import check_scheduler, check_workers
    if args.workers is not None:
        try:
            check_workers(args.workers)
        except ValueError as e:
            raise UsageError(str(e)) from None
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit must be an integer >= 1, got {args.limit}")
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    if args.connect_timeout is not None:
        real("--connect-timeout", args.connect_timeout, lo=0, hi=3600, lo_open=True,
             unit="s")
    if args.no_worker_timeout is not None:
        real("--no-worker-timeout", args.no_worker_timeout, lo=0, hi=86400, lo_open=True,
             unit="s")


def cmd_run(args) -> int:
    """``pkmcross campaign run``."""
    from pkmcross.experiments.campaigns import report
    from pkmcross.experiments.campaigns.config import load_config
    from pkmcross.experiments.campaigns.run import CampaignError, execute, plan
    _check_run_flags(args)
    cfg, text = load_config(args.config)
    p = plan(cfg, args.out, resume=args.resume, limit=args.limit, toml_text=text,
             source=str(args.config))
    if args.heatmap:
        report.check_heatmap(p.schema.names, cfg, args.heatmap)
    where = (f"scheduler {args.scheduler}" if args.scheduler else
             f"a LocalCluster of {args.workers or _cores()} worker process(es)")
    err = sys.stderr

    def on_start(p, n_dead):           # under the directory's lock, before any cluster
        print(f"campaign {cfg.campaign_id}: {cfg.n_trials} trials ({cfg.n_cells} cell(s) × "
              f"{cfg.trials_per_cell}), case {cfg.case}; {len(p.stored)} stored, running "
              f"{len(p.pending)} in {len(p.chunks)} chunk(s) on {where}", file=err)
        if n_dead:
            print(f"  note: the previous run was interrupted (it ended without recording its "
                  f"end, e.g. killed); {len(p.stored)}/{cfg.n_trials} trials stored",
                  file=err)
        if p.n_duplicates:
            print(f"  note: {p.n_duplicates} trial id(s) are stored more than once", file=err)
    try:
        summary = execute(p, workers=args.workers, scheduler=args.scheduler,
                          progress=CampaignProgress(), where=where, on_start=on_start,
                          connect_timeout=args.connect_timeout,
                          no_worker_timeout=args.no_worker_timeout)
    except CampaignError as e:
        print(f"pkmcross campaign run: error: {' '.join(str(e).split())}", file=err)
        return 1
    rep = report.write_report(args.out, heatmap=args.heatmap, command_dir=args.out)
    _print_warnings(rep)
    left = summary["trials_total"] - summary["trials_stored"]
    print(f"{summary['trials_run']} trial(s) run in {summary['wall_s']:.1f} s; "
          f"{summary['trials_stored']}/{summary['trials_total']} stored"
          + (f" ({left} left: run the same command again to continue)" if left else ""))
    print(rep["headline"])
    print(f"report: {rep['summary']}")
    return 0


def _print_warnings(rep):
    for w in rep.get("warnings", ()):
        print(f"warning: {w}", file=sys.stderr)


def _cores():
    from pkmcross.experiments.batch import default_workers
    return default_workers()


def cmd_report(args) -> int:
    """``pkmcross campaign report``."""
    from pkmcross.experiments.campaigns import report
    rep = report.write_report(args.dir, heatmap=args.heatmap, command_dir=args.dir)
    _print_warnings(rep)
    print(rep["headline"])
    print(f"report: {rep['summary']}")
    return 0


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b


def _show(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _nearest_stored(table, cell, trial, per_cell):
    """The stored trial id nearest to (cell, trial) in run order, or None."""
    if table is None or table.num_rows == 0:
        return None
    ids = table["trial_id"].to_pylist()
    from pkmcross.experiments.campaigns.trial import parse_trial_id
    want = cell * per_cell + trial

    def dist(t):
        c, k = parse_trial_id(t)
        return abs(c * per_cell + k - want), t
    return min(ids, key=dist)


def cmd_replay(args) -> int:
    """``pkmcross campaign replay``."""
    from pathlib import Path

    import pyarrow.compute as pc

    from pkmcross.core.io import atomic_path, ensure_dir, write_csv
    from pkmcross.experiments.campaigns.config import CampaignConfig
    from pkmcross.experiments.campaigns.store import CampaignStore, StoreError
    from pkmcross.experiments.campaigns.trial import (TrialContext, metric_columns,
                                                      parse_trial_id, simulate_trial, trial_id)
    store = CampaignStore(args.dir)
    meta = store.meta() if store.path.is_dir() else None
    if meta is None:
        raise StoreError(f"{args.dir} is not a campaign directory (no campaign.json)")
    cfg = CampaignConfig.from_dict(meta["config"])
    if cfg.config_hash != meta.get("config_hash"):
        raise StoreError(f"{args.dir}/campaign.json: its configuration does not match its hash "
                         "(edited, or another pkmcross version)")
    try:
        cell, trial = parse_trial_id(args.trial_id)
    except ValueError as e:
        raise UsageError(f"TRIAL_ID: {e}") from None
    if not (0 <= cell < cfg.n_cells and 0 <= trial < cfg.trials_per_cell):
        raise UsageError(f"TRIAL_ID {args.trial_id} is not a trial of {cfg.campaign_id} "
                         f"(cells 0–{cfg.n_cells - 1}, trials 0–{cfg.trials_per_cell - 1})")
    args.trial_id = tid = trial_id(cell, trial)       # c0-t17 is c000-t0017
    table = store.read()
    rows = [] if table is None else table.filter(pc.equal(table["trial_id"], tid)).to_pylist()
    if not rows:
        near = _nearest_stored(table, cell, trial, cfg.trials_per_cell)
        raise UsageError(f"trial {tid} is not stored in {args.dir} yet (run the campaign to "
                         "store it)" + (f"; the nearest stored trial is {near}" if near else
                                        "; no trial is stored yet"))
    out = Path(args.out) if args.out else store.path / "replay"
    ensure_dir(out)
    stored = rows[0]
    ctx = TrialContext(cfg)
    print(f"replaying {args.trial_id} of {cfg.campaign_id} (cell {cell}, trial {trial}, "
          f"SeedSequence({cfg.seed}, spawn_key=({cell}, {trial})))", file=sys.stderr)
    row, res = simulate_trial(cfg, cell, trial, ctx)
    metric_names = [n for n, _ in metric_columns(ctx)]
    diffs = [k for k in stored if not _same(stored[k], row.get(k))]
    width = max(len(n) for n in metric_names)
    print(f"{'metric':<{width}}  {'stored':>24}  {'replayed':>24}")
    for n in metric_names:
        if n in ("error", "warnings") and not stored[n] and not row[n]:
            continue
        mark = "" if _same(stored[n], row[n]) else "   ≠ DIFFERS"
        print(f"{n:<{width}}  {_show(stored[n]):>24}  {_show(row[n]):>24}{mark}")
    others = [k for k in diffs if k not in metric_names]
    for k in others:
        print(f"{k}: stored {_show(stored[k])}, replayed {_show(row.get(k))}   ≠ DIFFERS")
    if res is not None:
        from pkmcross.viz import plotting
        fig = out / f"{args.trial_id}_fig5.png"
        with atomic_path(fig) as tmp:
            plotting.fig5(res, tmp, title=f"{cfg.campaign_id} {args.trial_id}: "
                          f"{'crossed' if row['crossings_ok'] else 'FAILED'} "
                          f"({row['crossings_ok_count']}/{row['crossings_planned']}), "
                          f"status {row['status']}")
        csv = write_csv(out / f"{args.trial_id}_timeseries.csv", res.columns())
        print(f"wrote {fig} and {csv}")
    else:
        print(f"the trial raised ({row['error']}); no figure or time series")
    if diffs:
        print(f"replay differs from the stored row in {len(diffs)} value(s): "
              f"{', '.join(diffs[:8])}")
        return 1
    print(f"replay reproduces all {len(stored)} stored values exactly")
    return 0


# --------------------------------------------------------------------------- standalone

def main(argv=None) -> int:
    """``python -m pkmcross.cli.campaign ACTION ...`` (the same as ``pkmcross campaign``):
    exit 0 done, 1 (see each action), 2 refused input, 130 interrupted (143 SIGTERM)."""
    import signal
    import threading

    from pkmcross.cli.common import ParseError, Parser
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = Parser(prog="pkmcross")
    add_parser(parser.add_subparsers(dest="command", required=True))
    try:
        args = parser.parse_args(["campaign", *argv])
    except ParseError as e:
        print(f"{e.prog}: error: {' '.join(str(e).split())} (see {e.prog} --help)",
              file=sys.stderr)
        return 2
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 0
    args._argv = ["campaign", *argv]
    prog = f"pkmcross campaign {args.campaign_command}"

    class _Terminated(KeyboardInterrupt):
        pass

    def on_term(signum, frame):
        raise _Terminated("terminated (SIGTERM)")

    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, on_term)
    try:
        return int(args.func(args))
    except KeyboardInterrupt as e:
        print(f"{prog}: interrupted; finished chunks are kept (run the same command again to "
              "continue)" if args.campaign_command == "run" else f"{prog}: interrupted",
              file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130
    except (PkmcrossError, ValueError, OSError) as e:
        print(f"{prog}: error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return 2
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
