"""Command line: ``kinsens run STUDY.toml ...``, ``kinsens list``, ``kinsens bench``.

Thin: parse, load a validated StudySpec, check the resources, call the public
API, write outputs. No traceback reaches the user: a study-file or
command-line mistake is one line ``kinsens: error: ...`` and exit status 2; an
internal error is one line naming a log file that holds the traceback
(``--debug`` prints it instead) and exit status 1; Ctrl-C exits 130 and
SIGTERM 143, each with one line.
"""

from __future__ import annotations

import argparse
import datetime
import os
import signal
import sys
import traceback
from contextlib import contextmanager
from pathlib import Path

from kinsens._validation import StudyError
from kinsens.output import OutputError

__all__ = ["Terminated", "crash_log_dir", "main"]

EXIT_ERROR, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_TERMINATED = 2, 1, 130, 143
BACKEND_CHOICES = ["loky", "threading", "sequential", "dask"]
SCHEDULER_TIMEOUT_S = 3.0


class Terminated(BaseException):
    """Raised in the main thread by the SIGTERM handler (a BaseException, like KeyboardInterrupt,
    so that no ``except Exception`` on the way swallows it)."""


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line (the shape of every other kinsens error)."""

    def error(self, message):
        self.exit(EXIT_ERROR, f"kinsens: error: {message} (see `{self.prog} --help`)\n")


def _version() -> str:
    from kinsens import __version__

    return __version__


def _parser() -> argparse.ArgumentParser:
    p = _OneLineParser(prog="kinsens", description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("--version", action="version", version=f"kinsens {_version()}")
    p.add_argument("--debug", action="store_true", help="print the traceback of an internal error "
                                                       "instead of writing it to a log file")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)
    r = sub.add_parser("run", help="run study files and write their report folders", allow_abbrev=False)
    r.add_argument("study", nargs="+", help="path(s) of study files (TOML); `kinsens run studies/*.toml` "
                                          "regenerates every committed report")
    r.add_argument("--out", help="output folder, for a single study (default: reports/<study name>/)")
    r.add_argument("--n-jobs", type=int, help="parallel workers (overrides [run] n_jobs; -1 = all cores; "
                                              "capped at the core count for local backends)")
    r.add_argument("--backend", choices=BACKEND_CHOICES, help="joblib backend (overrides [run] backend)")
    r.add_argument("--scheduler", help="dask.distributed scheduler address, with --backend dask")
    r.add_argument("--samples", type=int, help="override [analysis] samples (a power of 2)")
    r.add_argument("--quick", action="store_true", help="reduced sample sizes, for CI and smoke tests")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    r.add_argument("--no-figures", action="store_true", help="write the tables only (faster)")
    r.add_argument("--fresh", action="store_true",
                   help="ignore the checkpoints of an interrupted run of the same study (they are kept otherwise "
                        "and reused)")
    r.add_argument("--dry-run", action="store_true",
                   help="validate, print the resource estimate (memory, FK evaluations, wall time) and exit "
                        "without computing or writing")
    r.add_argument("--max-memory", metavar="SIZE",
                   help="refuse a study whose estimated peak memory exceeds SIZE (e.g. 4G, 512M; default: the "
                        "available memory, MemAvailable of /proc/meminfo)")
    r.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sub.add_parser("list", help="registered mechanisms, their error sources, models and methods")
    b = sub.add_parser("bench", help="benchmarks against baselines measured in the same run (bench.json, bench.md)",
                       allow_abbrev=False)
    b.add_argument("--quick", action="store_true", help="small sizes (under 2 minutes); figures, not targets")
    b.add_argument("--out", default="reports/bench", help="output folder (default: reports/bench/)")
    b.add_argument("--quiet", action="store_true", help="no progress messages")
    return p


def _cmd_list() -> int:
    from kinsens.mechanisms import MECHANISMS, MODELS
    from kinsens.study.spec import METHODS, mechanism_keys

    for key in sorted(MECHANISMS):
        cls = MECHANISMS[key]
        doc = (cls.__doc__ or "").strip()
        print(f"{key}: {doc.splitlines()[0] if doc else cls.__name__}")
        print(f"  models: {', '.join(cls.models)}")
        print(f"  [mechanism] keys: type = \"{key}\", {', '.join(mechanism_keys(key)) or 'no other'}")
        for mech in cls.examples():
            print(f"  example {mech.describe()}")
            groups = "; ".join(f"{g.name} ({g.unit}): {', '.join(g.outputs)}" for g in mech.output_groups)
            print(f"    outputs: {groups}")
            for g in ("linear", "angular"):
                names = [s.name for s in mech.sources if s.group == g]
                if names:
                    print(f"    {g} sources ({'mm' if g == 'linear' else 'deg'}): {', '.join(names)}")
    print(f"models: {', '.join(MODELS)}")
    print(f"methods: {', '.join(METHODS)}")
    return 0


def _warn(msg: str) -> None:
    print(f"kinsens: warning: {msg}", file=sys.stderr)


def _cmd_run(args) -> int:
    from kinsens.output import MIN_FREE_BYTES, check_destination
    from kinsens.resources import (
        available_memory,
        cap_n_jobs,
        check_dask_installed,
        check_memory,
        check_scheduler,
        estimate,
        parse_size,
    )
    from kinsens.study.spec import load_study

    cl = "<command line>"
    if args.out is not None and len(args.study) > 1:
        raise StudyError(cl, "--out", "applies to a single study; each study writes "
                         "reports/<study name>/ by default.")
    if args.max_memory is not None:
        try:
            limit, source = parse_size(args.max_memory), f"--max-memory {args.max_memory}"
        except ValueError as exc:
            raise StudyError(cl, "--max-memory", str(exc)) from None
    else:
        limit, source = available_memory(), "available memory (MemAvailable)"
    specs = [load_study(path) for path in args.study]  # validate every file before running any
    plans = []
    for spec in specs:
        _check_overrides(args, spec)
        backend = args.backend or spec.backend
        if args.n_jobs is not None:
            n_jobs, warning = cap_n_jobs(args.n_jobs, backend, name="--n-jobs")
            where = f"{cl}:"
        else:
            n_jobs, warning = cap_n_jobs(spec.n_jobs, backend)
            where = f"{spec.path}: [run]"
        if warning:
            _warn(f"{where} {warning}")
        scheduler = args.scheduler or (spec.scheduler if backend == "dask" else None)
        check_dask_installed(spec, args.backend)
        if backend == "dask" and scheduler and spec.methods:
            if args.scheduler:
                check_scheduler(scheduler, SCHEDULER_TIMEOUT_S)
            else:
                check_scheduler(scheduler, SCHEDULER_TIMEOUT_S, path=spec.path, section="run", key="scheduler")
        mech = spec.build_mechanism()
        # the measured FK rate (for the wall-time estimate) only where it is printed: it costs ~1 s
        run_jobs = n_jobs if warning else args.n_jobs  # what run_study is given (None: the study's)
        est = estimate(spec, mech, samples=args.samples, quick=args.quick, n_jobs=run_jobs, backend=backend,
                       scheduler=scheduler, measure=args.dry_run, figures=not args.no_figures)
        if args.dry_run:
            from kinsens.pipeline import prepare

            prepare(spec)  # the workspace and points reachable and regular before a plan is printed for them
            print(est.text())
        check_memory(est, limit, spec.path, source=source)
        out = args.out if args.out is not None else Path("reports") / spec.name
        check_destination(out, required_bytes=max(MIN_FREE_BYTES, est.report_bytes))  # before any computation
        # pass n_jobs only when it was capped, so that the manifest keeps the study's own setting otherwise
        plans.append((spec, out, run_jobs, backend, scheduler))
    if args.dry_run:
        for spec, out, *_ in plans:
            print(f"{spec.path}: valid; a run would write {out}")
        return 0
    from kinsens.pipeline import run_study

    for spec, out, n_jobs, backend, scheduler in plans:
        ctx = run_study(spec, out=out, n_jobs=n_jobs, backend=backend if args.backend else None,
                        scheduler=scheduler if args.scheduler else None, samples=args.samples, quick=args.quick,
                        quiet=args.quiet, figures=not args.no_figures, fresh=args.fresh)
        if not args.quiet:
            print(ctx.summary_text)
        report = ctx.out / "report.html"
        print(f"kinsens: wrote {report if report.is_file() else ctx.out}", file=sys.stderr)
    return 0


def _check_overrides(args, spec) -> None:
    from kinsens.study.spec import BOUNDS, MAX_SAMPLES

    if args.samples is not None and (args.samples < 4 or args.samples > MAX_SAMPLES
                                     or args.samples & (args.samples - 1)):
        raise StudyError("<command line>", "--samples", f"must be a power of 2 in [4, {MAX_SAMPLES}]. "
                         f"Got {args.samples} instead.")
    lo, hi = BOUNDS[("run", "n_jobs")]
    if args.n_jobs is not None and (args.n_jobs == 0 or not lo <= args.n_jobs <= hi):
        raise StudyError("<command line>", "--n-jobs", f"must be a non-zero integer in [{lo}, {hi}] (-1 = all "
                         f"cores). Got {args.n_jobs} instead.")
    if args.scheduler is not None:
        if (args.backend or spec.backend) != "dask":
            raise StudyError("<command line>", "--scheduler", "applies to --backend dask only.")
        s = args.scheduler
        if not (0 < len(s) <= 300 and s.isprintable() and not any(c.isspace() for c in s)):
            raise StudyError("<command line>", "--scheduler", "must be a scheduler address such as "
                             "tcp://host:8786 (no spaces, at most 300 characters).")


# --------------------------------------------------------------------------- #
# errors, signals, logs
# --------------------------------------------------------------------------- #
def crash_log_dir() -> Path:
    """Where internal-error logs go: $XDG_CACHE_HOME/kinsens, else ~/.cache/kinsens."""
    base = os.environ.get("XDG_CACHE_HOME")
    if not base or not os.path.isabs(base):
        base = os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "kinsens"


def _write_crash_log(exc: BaseException, argv) -> Path | None:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = (f"kinsens {_version()} internal error, {datetime.datetime.now().isoformat(timespec='seconds')}\n"
            f"argv: {list(argv) if argv is not None else sys.argv[1:]!r}\n"
            f"python: {sys.version.split()[0]}\ncwd: {os.getcwd()}\n\n"
            + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    folder = crash_log_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"crash-{stamp}-{os.getpid()}.log"
        with open(path, "x", encoding="utf-8") as f:
            f.write(text)
        return path
    except OSError:
        return None


def _is_validation_error(exc: BaseException) -> bool:
    """A ValueError/TypeError raised by a user-facing check (kinsens._validation or the study loader)."""
    if not isinstance(exc, (ValueError, TypeError)):
        return False
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb.tb_frame.f_code.co_filename
        tb = tb.tb_next
    here = os.path.dirname(os.path.abspath(__file__))
    checks = (os.path.join(here, "_validation.py"), os.path.join(here, "study", ""))
    return last is not None and os.path.abspath(last).startswith(checks)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 2000 else text[:1995] + " ..."


@contextmanager
def _sigterm_raises():
    """Turn SIGTERM into :class:`Terminated` in the main thread (a no-op elsewhere)."""
    def handler(signum, frame):
        raise Terminated()

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # not the main thread of the main interpreter
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _dispatch(args) -> int:
    if args.command == "list":
        return _cmd_list()
    if args.command == "bench":
        from kinsens.bench.suite import main_bench

        out = main_bench(quick=args.quick, out=Path(args.out), quiet=args.quiet)
        if not args.quiet:
            print((out / "bench.md").read_text())
        return 0
    return _cmd_run(args)


def main(argv=None) -> int:
    """Entry point; returns the exit status (0 ok, 2 a mistake, 1 an internal error, 130/143 interrupted)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a one-line usage error
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_ERROR)
    debug = getattr(args, "debug", False)
    with _sigterm_raises():
        try:
            return _dispatch(args)
        except (StudyError, OutputError) as exc:
            print(f"kinsens: error: {_one_line(exc)}", file=sys.stderr)
            return EXIT_ERROR
        except BrokenPipeError:  # `kinsens list | head`: the reader left; not an error of kinsens
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
            except (OSError, ValueError):
                pass
            return EXIT_INTERNAL
        except KeyboardInterrupt:
            print("kinsens: interrupted (Ctrl-C); no report was written and any previous report is unchanged (finished "
                  "Monte-Carlo ranges are kept for the next run of the study to resume from).",
                  file=sys.stderr)
            return EXIT_INTERRUPTED
        except Terminated:
            print("kinsens: terminated (SIGTERM); no report was written and any previous report is unchanged (finished "
                  "Monte-Carlo ranges are kept for the next run of the study to resume from).",
                  file=sys.stderr)
            return EXIT_TERMINATED
        except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback for the user
            if _is_validation_error(exc):
                print(f"kinsens: error: {_one_line(exc)}", file=sys.stderr)
                return EXIT_ERROR
            if debug:
                traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
                return EXIT_INTERNAL
            log = _write_crash_log(exc, argv)
            what = "out of memory" if isinstance(exc, MemoryError) else f"{type(exc).__name__}"
            where = f"the traceback is in {log}" if log else "rerun with --debug for the traceback"
            print(f"kinsens: internal error ({what}); this is a bug in kinsens, not in your study: {where} "
                  "(please attach it to a bug report). Nothing was written.", file=sys.stderr)
            return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
