"""Command line: ``spacempc <command> ...`` (also ``python -m spacempc``).

A thin layer over the library: every command parses its arguments, makes one library call
(:mod:`spacempc.scenario`) and prints what it got. Commands live in :data:`COMMANDS`; a new one
is a function decorated with :func:`command`.

Exit status: 0 success, 2 user mistake (bad scenario, bad ``--set``, missing file, unusable
``--out``, bad arguments; one line ``spacempc: error: ...`` on stderr, never a traceback),
3 the infrastructure failed (a campaign's worker process died or its Dask scheduler was lost:
one line saying how many runs remain; rerunning the same command finishes them), 130
interrupted. Set ``SPACEMPC_DEBUG=1`` to get the traceback of a user error too.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from spacempc import scenario as sc
from spacempc.progress import configure_logging
from spacempc.sim import metrics as mx

PROG = "spacempc"
EXIT_OK = 0
EXIT_USAGE = 2
EXIT_INFRASTRUCTURE = 3
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad command-line arguments (raised by the parser instead of exiting)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        raise UsageError(f"{message} (see '{self.prog} --help')")


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]


COMMANDS: dict[str, Command] = {}


def command(name: str, help: str, configure: Callable[[argparse.ArgumentParser], None] = lambda p: None):
    """Register ``handler(args) -> exit status`` as subcommand ``name``."""

    def deco(handler):
        COMMANDS[name] = Command(name, help, configure, handler)
        return handler

    return deco


# ----------------------------------------------------------------------------------------------
# Shared arguments
# ----------------------------------------------------------------------------------------------


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
        help="override one scenario key, e.g. --set solver.N=100 --set actuator.kind=ideal "
             "(VALUE is a TOML literal; bare words are strings); repeatable",
    )


def _add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO|FILE.toml",
                   help=f"built-in scenario ({', '.join(sc.list_builtin())}) or a scenario file")
    _add_set(p)


def _add_out(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", required=True, metavar="DIR",
                   help=f"output directory for {what}; written atomically (a previous result "
                        "there is replaced, any other non-empty directory is refused)")
    p.add_argument("--no-figures", dest="figures", action="store_false",
                   help="skip the figures (faster)")


def _fmt(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _print_metrics(name: str, metrics, out=None) -> None:
    """The headline metrics (``Metrics`` fields shown by ``"summary"``), one per line (all of
    them are in metrics.json)."""
    out = sys.stdout if out is None else out
    keys = [k for k in mx.names("summary") if k in metrics] or [
        k for k, v in metrics.items() if isinstance(v, (int, float, str, type(None)))][:12]
    print(f"{name}:", file=out)
    for k in keys:
        print(f"  {k:<22} {_fmt(metrics[k])}", file=out)


def _verdict(name: str, metrics: dict, out=None, err=None) -> None:
    """The run's verdict beside the solver's health, one line on stdout; a mission that failed
    also gets a warning on stderr (a clean solver does not mean the target was reached)."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    reached = metrics.get("target_reached")
    health = "clean" if metrics.get("clean") else "not clean"
    fe = metrics.get("final_error_m")
    if reached is None:
        print(f"verdict: no target to reach; solver {health}", file=out)
        return
    where = f"final error {_fmt(fe)} m" if fe is not None else "final error unknown"
    if reached:
        print(f"verdict: target reached ({where}, settled in {_fmt(metrics.get('settling_time_s'))} s); "
              f"solver {health}", file=out)
        return
    print(f"verdict: target NOT reached ({where}, not settled in the task.settle_band band at the end); "
          f"solver {health}", file=out)
    print(f"spacempc: warning: {name}: target not reached: {where}, outside the settling band "
          f"(task.settle_band) at the end of the run", file=err)


def _warn_if_prediction_unstable(name: str, metrics: dict, out=None) -> None:
    """One warning line on stderr when the horizon's Euler step amplifies a decaying mode of the
    model (``prediction_euler_growth`` above the limit): then C/GMRES optimises a prediction
    that explodes, and no solver setting makes up for it."""
    from spacempc.solver.discretisation import GROWTH_LIMIT

    g = metrics.get("prediction_euler_growth")
    if g is None or not g > GROWTH_LIMIT:
        return
    out = sys.stderr if out is None else out
    lim = metrics.get("prediction_dtau_limit_s")
    fix = (f"stable below T_f/N = {_fmt(lim)} s: raise solver.N or lower horizon.T_f_s, or soften the "
           f"stiff element" if lim is not None else "raise solver.N or lower horizon.T_f_s")
    print(f"spacempc: warning: {name}: the horizon step T_f/N is too large for the model's fastest "
          f"modes: the Euler prediction grows a decaying mode {_fmt(g)}x over the horizon ({fix}; "
          f"metrics.json: prediction_euler_growth)", file=out)


def _warn_if_not_clean(name: str, metrics: dict, out=None) -> None:
    """One warning line on stderr when a run was not clean (degraded or failed samples, or an
    incomplete run): the headline numbers above it are then not the solver's best."""
    if metrics.get("clean", True):
        return
    out = sys.stderr if out is None else out
    n = metrics.get("n_samples", "?")
    parts = [f"{metrics.get('n_degraded', 0)} degraded", f"{metrics.get('n_failed', 0)} failed"]
    if metrics.get("completed") is False:
        parts.append("the run stopped early")
    print(f"spacempc: warning: {name}: run not clean: {', '.join(parts)} of {n} samples "
          f"(column 'status' of trajectory.csv)", file=out)


# ----------------------------------------------------------------------------------------------
# Commands
# ----------------------------------------------------------------------------------------------


def _configure_run(p):
    _add_scenario(p)
    _add_out(p, "trajectory.csv, metrics.json, scenario.toml and figures")
    p.add_argument("--animate", action="store_true",
                   help="also write animation.gif (planar scenarios: the bodies moving)")


@command("run", "run one closed loop and write its trajectory, metrics, scenario and figures",
         _configure_run)
def _cmd_run(args) -> int:
    metrics = sc.run_to_dir(args.scenario, args.out, args.overrides, figures=args.figures,
                            animate=args.animate)
    _print_metrics(str(args.scenario), metrics)
    _verdict(str(args.scenario), metrics)
    _warn_if_prediction_unstable(str(args.scenario), metrics)
    _warn_if_not_clean(str(args.scenario), metrics)
    print(f"wrote {args.out}")
    return EXIT_OK


def _configure_reproduce(p):
    _add_set(p)
    _add_out(p, "DIR/direct/, DIR/cooperative/ and DIR/summary.json")
    p.add_argument("--all", dest="all", action="store_true",
                   help="also the planar scenarios (planar_direct, planar_cooperative, "
                        "planar_cooperative_free), each with animation.gif")


@command("reproduce", "run both paper scenarios (Figs. 3-6 and 7-10) into DIR/<scenario>/; "
                      "--all adds the planar ones", _configure_reproduce)
def _cmd_reproduce(args) -> int:
    from spacempc.runs import ALL_SCENARIOS, PAPER_SCENARIOS

    names = ALL_SCENARIOS if args.all else PAPER_SCENARIOS
    summary = sc.reproduce(args.out, args.overrides, figures=args.figures, scenarios=names,
                           animate=args.all)
    for name, metrics in summary.items():
        _print_metrics(name, metrics)
        _verdict(name, metrics)
        _warn_if_prediction_unstable(name, metrics)
        _warn_if_not_clean(name, metrics)
    print(f"wrote {args.out}")
    return EXIT_OK


def _configure_compare(p):
    p.add_argument("scenario", metavar="SCENARIO|all",
                   help="base scenario (built-in name or file); 'all' = both paper scenarios")
    _add_set(p)
    _add_out(p, "comparison.md, comparison.csv, summary.json and figures")
    p.add_argument("--variants", default=None, metavar="A,B,...",
                   help="comma-separated variants (default: all; 'paper' is always included)")
    p.add_argument("--duration", dest="duration_s", type=float, default=None, metavar="SECONDS",
                   help="simulated time instead of the scenario's (s)")


@command("compare", "run the paper's deadband and each anti-chatter/fuel remedy; table and figures",
         _configure_compare)
def _cmd_compare(args) -> int:
    from spacempc.studies.compare import compare_to_dir

    table = compare_to_dir(args.scenario, args.out, variants=args.variants,
                           overrides=args.overrides, duration_s=args.duration_s,
                           figures=args.figures)
    sys.stdout.write(table.to_markdown())
    print(f"wrote {args.out}")
    return EXIT_OK


def _configure_cache(p):
    p.add_argument("--clear", action="store_true", help="delete every cached kernel folder")


@command("cache", "show (or --clear) the compiled-kernel cache ($SPACEMPC_CACHE_DIR or ~/.cache/spacempc)",
         _configure_cache)
def _cmd_cache(args) -> int:
    from spacempc import codegen

    if args.clear:
        print(f"removed {codegen.clear_disk_cache()} cached kernel folders from {codegen.cache_dir()}")
        return EXIT_OK
    entries = codegen.cache_entries()
    total = sum(size for _, size in entries)
    print(f"{codegen.cache_dir()}: {len(entries)} cached kernel folders, {total / 1e6:.1f} MB")
    for name, size in entries:
        print(f"  {name}  {size / 1e3:.0f} kB")
    return EXIT_OK


@command("list", "list the built-in scenarios and model kinds")
def _cmd_list(args) -> int:
    print("scenarios:")
    for name in sc.list_builtin():
        s = sc.load(name)
        print(f"  {name:<24} {s.scenario.description}")
    print("models:")
    for spec in sc.MODEL_KINDS.values():
        print(f"  {spec.name:<24} {spec.description} (nx={spec.nx}, nu={spec.nu})")
    return EXIT_OK


def _configure_show(p):
    _add_scenario(p)
    p.add_argument("--no-comments", dest="comments", action="store_false",
                   help="plain TOML without the unit/doc comments")


@command("show", "print the fully resolved scenario as TOML", _configure_show)
def _cmd_show(args) -> int:
    s = sc.load(args.scenario, args.overrides)
    sys.stdout.write(s.to_toml(comments=args.comments))
    return EXIT_OK


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _configure_campaign(p):
    p.add_argument("spec", metavar="CAMPAIGN|SPEC.toml",
                   help="built-in campaign (direct, cooperative) or a campaign spec file")
    p.add_argument("--runs", type=_positive_int, default=None, metavar="N",
                   help="number of runs (run ids 0..N-1; default: the spec's campaign.runs)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="campaign folder; an interrupted campaign resumes there, skipping done runs")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                   help="local worker processes (default: all cores; 1 = in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed scheduler instead, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--retry-failed", action="store_true", help="run again the runs recorded as errors")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="skip the histograms")


@command("campaign", "Monte Carlo campaign: dispersed parameters and faults, runs in parallel",
         _configure_campaign)
def _cmd_campaign(args) -> int:
    from spacempc.studies import campaign

    s = campaign.run_campaign(args.spec, args.out, runs=args.runs, workers=args.workers,
                              scheduler=args.scheduler, progress=args.progress, figures=args.figures,
                              retry_failed=args.retry_failed)
    rate = s["success_rate"]
    print(f"{s['name']}: {s['n_success']}/{s['runs']} runs succeeded"
          f" ({100 * rate:.1f} %)" if rate is not None else f"{s['name']}: no runs")
    if s["n_errors"]:
        print(f"  {s['n_errors']} runs raised an error (see summary.json)")
    for m in mx.names("histogram"):
        q = s["percentiles"].get(m)
        if q:
            print(f"  {m:<16} p50 {_fmt(q['p50'])}  p95 {_fmt(q['p95'])}  max {_fmt(q['max'])}")
    if s["worst"]:
        w = s["worst"][0]
        print(f"  worst: run {w['run_id']} (seed {w['seed']}): {w['reasons'] or 'success'}")
    print(f"wrote {args.out}")
    return EXIT_OK


def _configure_bench(p):
    from spacempc.studies.bench import add_arguments

    add_arguments(p)


@command("bench", "benchmark C/GMRES (N, kmax, shooting, derivatives) against IPOPT; table and plot",
         _configure_bench)
def _cmd_bench(args) -> int:
    from spacempc.studies.bench import main_from_args

    main_from_args(args)
    return EXIT_OK


# ----------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Nonlinear MPC (C/GMRES) of cooperating space robots (Kannan et al. 2017).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for cmd in COMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.configure(p)
        p.set_defaults(_handler=cmd.handler)
    return parser


def _error(message: str) -> int:
    message = " ".join(str(message).split())  # exactly one line
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (never raises for a user mistake)."""
    debug = bool(os.environ.get("SPACEMPC_DEBUG"))
    configure_logging(logging.DEBUG if debug else logging.INFO)
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "_handler", None) is None:
            return _error("missing COMMAND; one of: " + ", ".join(COMMANDS)
                          + f" (see '{PROG} --help')")
        return args._handler(args)
    except (sc.ScenarioError, sc.OutputError, UsageError) as e:
        if debug:
            traceback.print_exc()
        return _error(str(e))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `spacempc show direct | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:  # pragma: no cover
            pass
        return EXIT_OK
    except Exception as e:
        from spacempc.studies.campaign import InfrastructureError

        if not isinstance(e, InfrastructureError):
            raise
        if debug:
            traceback.print_exc()
        _error(str(e))
        return EXIT_INFRASTRUCTURE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
