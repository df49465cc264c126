"""The ``ilc`` command line: a thin layer over the library.

Exit codes: 0 ok, 1 an error the workbench detected (one red line, the
traceback only with ``--debug``), 2 a usage error.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import click

from ilc import __version__
from ilc.errors import IlcError

from ilc.paths import DEFAULT_FMU, DEFAULT_MODEL, DEFAULT_PACKAGE


class Interrupted(Exception):
    """Ctrl-C during a run, with the directory that keeps its completed cycles (None: nothing kept)."""

    def __init__(self, run_dir: Path | None):
        self.run_dir = run_dir


def _errors(fn):
    """Turn the workbench's own errors into one red message and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        ctx = click.get_current_context()
        try:
            return fn(*args, **kwargs)
        except (IlcError, FileNotFoundError) as exc:
            if ctx.find_root().params.get("debug"):
                raise
            click.secho(f"error: {exc}", fg="red", err=True)
            sys.exit(1)
        except Interrupted as exc:
            if exc.run_dir is None:
                click.secho("interrupted before the first cycle completed; nothing was kept", fg="yellow",
                            err=True)
            else:
                click.secho(f"interrupted: completed cycles are kept in {exc.run_dir}; continue with "
                            f"`ilc run --resume {exc.run_dir}`", fg="yellow", err=True)
            sys.exit(130)
        except KeyboardInterrupt:
            click.secho("interrupted", fg="yellow", err=True)
            sys.exit(130)

    return wrapper


# --------------------------------------------------------------------------
# options shared by several commands, each a small function

def _level() -> int:
    """The verbosity: 0 normal, -1 per -q (-1: no progress, -2: failures and paths only), +1 per -v."""
    ctx = click.get_current_context(silent=True)
    return int((ctx.find_root().obj or {}).get("level", 0)) if ctx is not None else 0


def _set_option(fn):
    """``--set KEY=VALUE`` (repeatable): a campaign key overridden for this run, checked like the file."""
    return click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
                        help="Override a campaign key, e.g. --set ilc.eta=0.3 --set 'switch.sp=80 bar' "
                             "(repeatable; checked like the file; the run's campaign.yaml records it).")(fn)


def parse_settings(settings: tuple[str, ...] | list[str]) -> dict | None:
    """``("ilc.eta=0.3", "switch.sp=80 bar")`` -> ``{"ilc": {"eta": 0.3}, "switch": {"sp": "80 bar"}}``.

    The value is read as YAML (``0.3`` a number, ``[1, 2]`` a list, ``null``
    removes an inherited key), so it means what it would in the file.
    """
    import yaml

    out: dict = {}
    for item in settings:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not part for part in key.split(".")):
            raise click.BadParameter(f"expected KEY=VALUE with a dotted campaign key (ilc.eta=0.3), "
                                     f"found {item!r}", param_hint="--set")
        if "[" in key:
            raise click.BadParameter(f"{key}: list items cannot be set one by one; set the whole list, "
                                     f"e.g. --set 'disturbances=[...]'", param_hint="--set")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            raise click.BadParameter(f"{key}: the value {text!r} is not YAML ({exc.problem})",
                                     param_hint="--set") from None
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise click.BadParameter(f"{key}: {part} was set to a value before", param_hint="--set")
        node[leaf] = value
    return out or None


def _strict_option(fn):
    return click.option("--strict", is_flag=True,
                        help="Fail (exit 1) when an expectation is skipped, e.g. on a run shortened with "
                             "--cycles: for CI jobs that must judge everything.")(fn)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="ilc", message="%(prog)s %(version)s")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.option("-v", "--verbose", count=True, help="More output: -v the files read and the run directory "
              "at the start, -vv also the libraries' log (fmpy).")
@click.option("-q", "--quiet", count=True, help="Less output: -q no progress, -qq only failures, errors "
              "and the paths written.")
@click.pass_context
def cli(ctx, debug: bool, verbose: int, quiet: int):
    """Norm-optimal iterative learning control for injection-moulding machines.

    \b
    Examples:
      ilc build-fmu                         # modelica/ -> fmus/InjectionUnit.fmu
      ilc campaigns --copy mine             # the shipped campaigns, to edit
      ilc inspect fmus/Vendor.fmu           # what an FMU offers, and a plant: block
      ilc validate campaigns/paper.yaml     # check a campaign and its FMU
      ilc run campaigns/paper.yaml          # run it; prints where the report is
      ilc run campaigns/paper.yaml --cycles 5 --out /tmp/try
      ilc run campaigns/paper.yaml --junit paper.xml --strict   # expect: checked, JUnit for CI
      ilc run campaigns/paper.yaml --set ilc.eta=0.3 --cycles 10  # a quick try of a setting
      ilc run --resume runs/paper/20261213-101500
      ilc plot runs/paper/20261213-101500
      ilc compare runs/paper/A runs/machine/B
      ilc sweep campaigns/sweeps/robustness.yaml --workers 2
    """
    ctx.obj = {"level": verbose - quiet}
    if verbose >= 2:
        import logging

        logging.basicConfig(level=logging.DEBUG, format="%(name)s: %(message)s")


@cli.command("inspect")
@click.argument("fmu", type=click.Path(path_type=Path))
@click.option("--all", "all_variables", is_flag=True,
              help="Also list the exporter's internal variables (der(...), _assign_*).")
@_errors
def inspect_cmd(fmu: Path, all_variables: bool):
    """Show what an FMU offers and a plant: block to paste into a campaign.

    \b
    FMI version and interfaces; the inputs, outputs and parameters, then the
    other variables, with causality, variability, unit, start and description;
    directional derivatives, get/set state and the number of event
    indicators; a guessed role mapping.  FMU `default` is the shipped model
    (built first if needed), as `plant.fmu: default` in a campaign.
    Examples:
      ilc inspect default
      ilc inspect fmus/VendorInjection.fmu --all
    """
    from ilc.plant.inspection import render, summarise

    default = str(fmu) == "default" and not fmu.exists()
    if default:
        from ilc.export import build_fmu

        fmu = build_fmu(DEFAULT_PACKAGE, DEFAULT_MODEL, DEFAULT_FMU)
    click.echo(render(summarise(fmu), all_variables=all_variables, default=default))


@cli.command("build-fmu")
@click.option("--package", "package_dir", type=click.Path(path_type=Path), default=DEFAULT_PACKAGE,
              show_default=True, help="Modelica package directory (or a single .mo file).")
@click.option("--model", default=DEFAULT_MODEL, show_default=True, help="Fully qualified model name.")
@click.option("--out", type=click.Path(path_type=Path), default=DEFAULT_FMU, show_default=True,
              help="FMU to write.")
@click.option("--force", is_flag=True, help="Rebuild even if the sources are unchanged.")
@_errors
def build_fmu_cmd(package_dir: Path, model: str, out: Path, force: bool):
    """Build a model-exchange FMU from Modelica (only if the sources changed).

    \b
    Example:
      ilc build-fmu --model InjectionMoulding.Moulds.ThinWall --out fmus/ThinWall.fmu
    """
    from ilc.export import build_fmu, fmu_source_hash, source_hash

    before = fmu_source_hash(out) if out.exists() else None
    path = build_fmu(package_dir, model, out, force=force)
    state = "up to date" if (before is not None and before == source_hash(package_dir, model)
                             and not force) else "built"
    click.echo(f"{path} ({state})")


@cli.command()
@click.argument("campaign", type=click.Path(path_type=Path))
@click.option("--no-fmu", is_flag=True, help="Check the file only, not the FMU's variables.")
@_set_option
@_errors
def validate(campaign: Path, no_fmu: bool, settings: tuple[str, ...]):
    """Check a campaign (or sweep) file and, unless --no-fmu, its FMU mapping; list every problem.

    A sweep file (one with a base: key) is checked with every variant it makes.

    \b
    Examples:
      ilc validate campaigns/paper.yaml
      ilc validate campaigns/paper.yaml --set ilc.cycles=10   # would its expect: still fit?
    """
    from ilc.campaign import validate_campaign
    from ilc.sweep.spec import is_sweep_file, validate_sweep

    overrides = parse_settings(settings)
    if is_sweep_file(campaign):
        if overrides:
            raise click.UsageError("--set applies to campaign files; a sweep sets its keys under grid:")
        problems = validate_sweep(campaign, check_fmu=not no_fmu)
    else:
        problems = validate_campaign(campaign, check_fmu=not no_fmu, overrides=overrides)
    if problems:
        click.secho(f"{campaign}: {len(problems)} problem{'s' if len(problems) != 1 else ''}",
                    fg="red", err=True)
        for p in problems:
            click.echo(f"  * {p}", err=True)
        sys.exit(1)
    click.secho(f"{campaign}: ok", fg="green")
    resolved = getattr(problems, "campaign", None)
    if resolved is not None and not no_fmu:     # what the run does that the file does not say (an FMU is read)
        from ilc.learning.fit import fits_planned

        for line in fits_planned(resolved):
            click.echo(f"  note: {line}")


@cli.command()
@click.argument("campaign", type=click.Path(path_type=Path), required=False)
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Run directory (default runs/<campaign>/<timestamp>/).")
@click.option("--cycles", type=click.IntRange(min=1), default=None,
              help="Override ilc.cycles for a try-out: expectations beyond it are skipped.")
@_set_option
@click.option("--resume", "resume_dir", type=click.Path(path_type=Path), default=None,
              help="Continue an interrupted run in this directory.")
@click.option("--branch", is_flag=True,
              help="With --resume: continue an edited campaign.yaml as a new run folder (--out) seeded "
                   "with the old cycles; the old folder is left as it is.")
@click.option("--quiet", is_flag=True, help="No progress display (as ilc -q).")
@click.option("--junit", type=click.Path(path_type=Path), default=None,
              help="Write the campaign's expectations as JUnit XML, one test case each (for CI).")
@_strict_option
@click.option("--no-report", is_flag=True, help="Draw no figures and write no report (ilc report DIR does later).")
@_errors
def run(campaign: Path | None, out: Path | None, cycles: int | None, settings: tuple[str, ...],
        resume_dir: Path | None, branch: bool, quiet: bool, junit: Path | None, strict: bool, no_report: bool):
    """Run a campaign: cycles of trial + learning update, then figures and a report.

    The campaign's `expect:` is then checked: exit 1 when an expectation fails
    (each is listed); --junit FILE writes them for Jenkins or GitLab.

    \b
    Examples:
      ilc run campaigns/paper.yaml
      ilc run campaigns/paper.yaml --junit results/paper.xml --strict
      ilc run campaigns/paper.yaml --set ilc.eta=0.3 --set ilc.cycles=20
      ilc run campaigns/frozen_sprue.yaml --cycles 60
      ilc run --resume runs/paper/20261213-101500
      ilc run --resume runs/paper/20261213-101500 --branch --cycles 60 --out runs/paper/eta03
    """
    from rich.console import Console

    if (campaign is None) == (resume_dir is None):
        raise click.UsageError("give a CAMPAIGN file, or --resume DIR (not both)")
    if branch and resume_dir is None:
        raise click.UsageError("--branch continues a run: give it with --resume DIR")
    if settings and resume_dir is not None:
        raise click.UsageError("--set changes a campaign file; to continue a run with other settings, edit "
                               "its campaign.yaml and use --resume DIR --branch")
    level = _level() - quiet
    console = Console(stderr=True, highlight=False, quiet=level < 0, soft_wrap=True)
    started = time.perf_counter()
    # the report is drawn by a child process that imports matplotlib, pandas, ... while the cycles run
    reporter = None
    if not no_report:
        from ilc.report.child import ReportProcess

        reporter = ReportProcess()       # begun by _run_or_resume, once the campaign is prepared
    try:
        _run_reported(console, reporter, campaign, out, cycles, settings, resume_dir, branch, junit, strict, level,
                      started)
    finally:
        if reporter is not None:
            reporter.close()


def _run_reported(console, reporter, campaign, out, cycles, settings, resume_dir, branch, junit, strict, level,
                  started):
    """:func:`run` after its arguments are checked: the run, its summary, the report (``reporter``), the checks."""
    from rich.console import Console

    try:
        result = _run_or_resume(console, campaign, out, cycles, parse_settings(settings), resume_dir, branch,
                                verbose=level > 0, reporter=reporter, settings=settings)
    except (IlcError, FileNotFoundError) as exc:
        if junit is not None:       # the CI report says why there are no expectations to show
            from ilc.runs.expect import ERROR, Outcome, write_junit

            name = Path(campaign).stem if campaign is not None else Path(resume_dir).name
            write_junit(junit, name, [Outcome("run", "the campaign loads and runs", ERROR, str(exc),
                                              time.perf_counter() - started)])
        raise
    if reporter is not None:
        reporter.start(result.run_dir)      # drawn while the summary and the checks are printed here
    if result.stopped:
        console.print(f"[red]{result.stopped}[/red]")
    if level >= -1:
        _print_summary(Console(stderr=True, highlight=False, soft_wrap=True), result)
    _print_accuracy(Console(stderr=True, highlight=False, soft_wrap=True) if level >= -1 else None, result)
    _print_fit(Console(stderr=True, highlight=False, soft_wrap=True) if level >= -1 else None, result)
    _print_notice(result)
    if reporter is not None:
        from ilc.runs.store import StoreWriteError

        try:
            md, html = reporter.wait()
        except StoreWriteError as exc:   # the cycles are safe: say so, and how to draw the report later
            raise StoreWriteError(exc.path, exc.error, f"the run's {result.store.completed_cycles()} cycles are "
                                  f"committed in {result.run_dir} and intact; free space and draw the report "
                                  f"with `ilc report {result.run_dir}`") from None
        click.echo(f"report: {html}")
    failed = _check(result, junit, strict, level)
    if result.stopped:  # diverged or a trial failed: the report shows what was computed
        click.secho(f"error: {result.stopped}", fg="red", err=True)
        sys.exit(1)
    _exit_on_failures(result, failed, strict)


def _begin(reporter) -> None:
    """Before the cycles: what is loaded by now moved out of the garbage collector's way (``gc.freeze``:
    the imported libraries' objects are not walked again by each full collection during the run, and
    the report's child, forked next, shares their pages), then the child begun."""
    import gc

    gc.freeze()
    if reporter is not None:
        reporter.begin()


def _run_or_resume(console, campaign: Path | None, out: Path | None, cycles: int | None,
                   overrides: dict | None, resume_dir: Path | None, branch: bool, verbose: bool, reporter=None,
                   settings: tuple[str, ...] = ()):
    """The run of ``ilc run``: new, resumed or branched, with a progress line per cycle.

    A new run's meta.json records how it was asked for (``requested``: the campaign file as given,
    ``--set`` as typed, ``--cycles``), beside the resolved campaign it ran.

    ``reporter`` (:class:`ilc.report.child.ReportProcess`) is begun before the run opens its plant
    (a fork then shares what is imported by then, and no FMU).  Ctrl-C becomes :class:`Interrupted`
    with the directory that keeps the completed cycles.
    """
    from ilc.paths import display_path, runs_dir
    from ilc.runs.runner import progress_line
    from ilc.runs.session import branch as branch_run, prepare, resume as resume_run, start

    def show(total):
        def on_cycle(row):
            console.print(progress_line(row, total or row["cycle"]))
            if row["cycle"] >= min(END_IMPORTS_CYCLE, total or END_IMPORTS_CYCLE):
                _import_end_of_run()
        return on_cycle

    t0 = time.time()
    where: Path | None = resume_dir if not branch else out
    name = None                       # the campaign's, once it is loaded
    try:
        if branch:
            console.print(f"branching from {resume_dir}")
            _begin(reporter)
            return branch_run(resume_dir, out=out, cycles=cycles, on_cycle=show(cycles))
        if resume_dir is not None:
            console.print(f"resuming {resume_dir}")
            _begin(reporter)
            return resume_run(resume_dir, cycles=cycles, on_cycle=show(cycles))
        c = prepare(campaign, overrides=overrides)
        _begin(reporter)
        name = c.name
        if verbose:
            console.print("campaign: " + ", ".join(display_path(p) for p in c.sources))
            console.print("FMU: " + display_path(c.plant.fmu))
        where = out
        requested = {"campaign": str(campaign), "set": list(settings), "cycles": cycles}
        return start(c, cycles=cycles, out=out, on_cycle=show(cycles or c.ilc.cycles), meta={"requested": requested})
    except KeyboardInterrupt:
        if where is None and name is not None:     # the run folder the store chose, if it is still there
            made = [d for d in (runs_dir() / name).glob("*")
                    if (d / "meta.json").is_file() and (d / "meta.json").stat().st_mtime >= t0 - 1]
            where = max(made, key=lambda d: d.stat().st_mtime) if made else None
        if where is not None and not (Path(where) / "summary.csv").is_file():
            where = None        # no cycle completed: run_new removed the folder again
        raise Interrupted(Path(where) if where is not None else None) from None


#: from the cycle that ``ilc run`` stores as this one (or its last), a thread imports what the end of the run needs
END_IMPORTS_CYCLE = 20
_end_imports: list = []


def _import_end_of_run() -> None:
    """Import what the end of ``ilc run`` needs in this process (pandas: the summary lines and the
    checks), once, in a thread during the cycles.

    The cycles' work runs mostly in compiled code without the GIL (the trial, the Jacobians), so the
    import takes little from them, while after the last cycle it would take a core from the report's
    drawing (about 0.4 s of CPU: docs/speed.md).  From :data:`END_IMPORTS_CYCLE` on: before it the
    report's child process imports its own on the other core.
    """
    if _end_imports:
        return
    import threading

    def work():
        try:
            import pandas  # noqa: F401
            import ilc.report.rates  # noqa: F401
        except Exception:  # noqa: BLE001 - imported again (and said) where it is used
            pass

    thread = threading.Thread(target=work, name="ilc-end-imports", daemon=True)
    _end_imports.append(thread)
    thread.start()


def _check(result, junit: Path | None, strict: bool = False, level: int = 0) -> list:
    """Judge the campaign's expectations, list them, write JUnit; returns the failed ones
    (with ``strict``, the skipped ones count as failed)."""
    from ilc.runs.expect import FAILED, PASSED, failures, strict as strictly, write_junit

    outcomes = result.check()
    if strict:
        outcomes = strictly(outcomes)
    if result.campaign.expect is not None or result.campaign.ilc.constraints is not None:
        colour = {PASSED: "green", FAILED: "red"}
        for o in outcomes:
            if level >= -1 or o.status != PASSED:
                click.secho(o.line(), fg=colour.get(o.status, "yellow"))
    if junit is not None:
        props = {"campaign": result.campaign.source, "run_dir": str(result.run_dir or "in memory")}
        click.echo(f"junit: {write_junit(junit, result.campaign.name, outcomes, properties=props)}")
    return failures(outcomes)


def _exit_on_failures(result, failed: list, strict: bool) -> None:
    if failed:
        what = "failed or skipped (--strict)" if strict else "failed"
        click.secho(f"error: {len(failed)} expectation{'s' if len(failed) != 1 else ''} of "
                    f"{result.campaign.name} {what}: {', '.join(o.key for o in failed)}", fg="red", err=True)
        sys.exit(1)


def _print_accuracy(console, result) -> None:
    """What the integrator's accuracy is (integrator.json, measured on cycle 1; the line only with a
    ``console``), and a warning when it is too coarse for the campaign's tolerance."""
    from ilc.runs.accuracy import ACCURACY_FILE, line

    record = _run_record(result, ACCURACY_FILE)
    if record is None:
        return
    if console is not None:
        console.print(line(record))
    if record.get("warning"):
        click.secho(f"warning: {record['warning']}", fg="yellow", err=True)


def _run_record(result, name: str) -> dict | None:
    """A JSON record the run wrote beside its cycles (integrator.json, learning_notice.json), or None."""
    import json

    path = result.run_dir / name if result.run_dir is not None else None
    return json.loads(path.read_text(encoding="utf-8")) if path is not None and path.is_file() else None


def _print_notice(result) -> None:
    """A warning the learner found during the run (learning_notice.json, :attr:`ilc.learning.policy.LearningStep.notice`)."""
    from ilc.learning.policy import NOTICE_FILE

    record = _run_record(result, NOTICE_FILE)
    for notice in (record.get("notices") or [record]) if record is not None else []:
        click.secho(f"warning: {notice['warning']}", fg="yellow", err=True)


def _print_fit(console, result) -> None:
    """What ``model.fit`` found (the line only with a ``console``), and a warning when it was not used or a
    parameter ended at its range."""
    fit = result.model_fit
    if fit is None:
        return
    from ilc.learning.fit import ModelFit

    rec = ModelFit.from_dict(fit)
    if console is not None:
        console.print(rec.line())
    if not rec.used or rec.at_bound:
        click.secho(f"warning: {rec.line()}", fg="yellow", err=True)


def _print_summary(console, result) -> None:
    """The end-of-run lines: last errors, the first cycle within tolerance, fitted rates."""
    from ilc.learning.metrics import first_within_tolerance
    from ilc.report.rates import exponential_rate
    from ilc.runs.summary import largest_peak

    df = result.summary
    if not len(df):
        return
    last = df.iloc[-1]
    console.print(f"\n{result.store.name}: {len(df)} cycles; last: J_ex {last.J_ex:.4g}, J_ep {last.J_ep:.4g}, "
                  f"e_x_max {last.e_x_max:.4f} mm, e_p_max {last.e_p_max:.4f} bar")
    reached = first_within_tolerance(df)
    console.print(f"within 0.1 mm and 1 bar from cycle: {reached if reached else 'not reached'}")
    if (peak := largest_peak(df)) is not None:
        console.print(f"largest pressure from cycle 2: {peak[0]:.2f} bar at cycle {peak[1]}")
    for col in ("J_ex", "J_ep"):
        console.print(f"{col}: {exponential_rate(df[col].to_numpy(dtype=float)).text()}")


#: what ``ilc campaigns`` lists and copies: (folder under the shipped campaigns, heading)
_SHIPPED_KINDS = (("", "campaigns"), ("moulds", "moulds (mould: NAME)"), ("sweeps", "sweeps (ilc sweep FILE)"))


@cli.command()
@click.option("--copy", "copy_to", type=click.Path(path_type=Path), default=None,
              help="Copy them, with their moulds/ and sweeps/, into this folder (to edit, or to extend).")
@_errors
def campaigns(copy_to: Path | None):
    """List the shipped campaigns (section 5 and 6 of the paper, with their expect:), moulds and
    sweeps, or copy them all.

    \b
    Examples:
      ilc campaigns
      ilc campaigns --copy ci/campaigns     # then: ilc run ci/campaigns/paper.yaml
    """
    import shutil

    import yaml

    from ilc.paths import CAMPAIGNS

    groups = [(sub, head, sorted((CAMPAIGNS / sub).glob("*.yaml"))) for sub, head in _SHIPPED_KINDS]
    if copy_to is None:
        for sub, head, files in groups:
            click.echo(f"{head}:")
            for f in files:
                text = yaml.safe_load(f.read_text(encoding="utf-8")) or {}
                click.echo(f"  {f.stem:20s} {text.get('description', '')}\n  {'':20s} {f}")
        return
    pairs = [(f, copy_to / sub / f.name) for sub, _, files in groups for f in files]
    there = [str(t) for _, t in pairs if t.exists()]
    if there:
        raise IlcError(f"{copy_to}: would overwrite {', '.join(there)}; copy into a new folder")
    for source, target in pairs:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
        click.echo(str(target))


@cli.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--junit", type=click.Path(path_type=Path), default=None,
              help="Write the outcomes as JUnit XML, one test case each.")
@_strict_option
@_errors
def check(run_dir: Path, junit: Path | None, strict: bool):
    """Judge a run directory against its campaign's expectations (`expect:`); exit 1 if one fails.

    \b
    Example:
      ilc check runs/paper/20261213-101500 --junit results/paper.xml
    """
    from ilc.api import open_run

    result = open_run(run_dir, purpose="ilc check")
    if result.campaign.expect is None and result.campaign.ilc.constraints is None and junit is None:
        click.echo(f"{run_dir}: its campaign {result.campaign.name} states no expectations (expect:) and no "
                   "pressure ceiling (ilc.constraints)")
        return
    _exit_on_failures(result, _check(result, junit, strict, _level()), strict)


@cli.command()
@click.argument("sweep_file", type=click.Path(path_type=Path))
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Worker processes of a local Dask cluster (default: one per core); 0 = serially, "
                   "one child process at a time.")
@click.option("--scheduler", default=None, help="Address of an existing Dask scheduler, e.g. tcp://host:8786.")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Sweep directory (default runs/sweeps/<name>/); the same directory again continues it.")
@click.option("--dashboard", is_flag=False, flag_value="127.0.0.1:8787", default=None, metavar="[ADDRESS]",
              help="Start the local cluster's Dask dashboard (at ADDRESS, default 127.0.0.1:8787) and print "
                   "its link; off by default.")
@click.option("--quiet", is_flag=True, help="No progress display.")
@_errors
def sweep(sweep_file: Path, workers: int | None, scheduler: str | None, out: Path | None,
          dashboard: str | None, quiet: bool):
    """Run every variant of a sweep file; one results table, figures and a report.

    Progress is a bar on a terminal and a line per finished variant otherwise.
    Exit code 1 if every variant failed.  Interrupted (Ctrl-C), the same
    command again continues the sweep: it skips every variant with a record.

    \b
    Examples:
      ilc sweep campaigns/sweeps/robustness.yaml
      ilc sweep campaigns/sweeps/robustness.yaml --workers 2 --out /tmp/rob --dashboard
      ilc sweep my_sweep.yaml --scheduler tcp://10.0.0.5:8786
    """
    from ilc.runs.session import ensure_default_fmu
    from ilc.sweep import load_sweep
    from ilc.sweep.execute import default_out, run_sweep

    if dashboard is not None and workers == 0 and scheduler is None:
        raise click.UsageError("--dashboard shows a Dask cluster's work; --workers 0 starts none")

    s = None
    try:
        s = load_sweep(sweep_file, check_fmu=True, before_fmu_check=ensure_default_fmu)
        result = run_sweep(s, out=out, workers=workers, scheduler=scheduler, progress=not quiet and _level() >= 0,
                           dashboard=dashboard)
    except KeyboardInterrupt:
        from ilc.sweep.execute import done_records
        if s is None:
            click.secho("interrupted while reading the sweep file; nothing was run", fg="yellow", err=True)
            sys.exit(130)
        where = out if out is not None else default_out(s)
        n = len(done_records(where, [v.key for v in s.variants])) if where.is_dir() else 0
        click.secho(f"interrupted: {n} of {len(s.variants)} variants have their result in {where}; "
                    f"continue with `ilc sweep {sweep_file} --out {where}`", fg="yellow", err=True)
        sys.exit(130)
    counts = result.table["status"].value_counts()
    click.echo(f"{len(result.table)} variants ({len(result.ran)} run now, {len(result.skipped)} done before): "
               + ", ".join(f"{int(counts.get(k, 0))} {k}" for k in ("ok", "diverged", "failed", "lost")
                           if k != "lost" or counts.get(k, 0)))
    click.echo(f"table: {result.path / 'results.parquet'}")
    click.echo(f"report: {result.report_html}")
    bad = result.table[result.table["status"].isin(["failed", "lost"])]
    if len(result.table) and len(bad) == len(result.table):
        first = bad.iloc[0]
        click.secho(f"error: all {len(bad)} variants failed; the first, {first['variant']}: "
                    f"{str(first['reason']).splitlines()[0][:300]}", fg="red", err=True)
        sys.exit(1)


@cli.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@_errors
def plot(run_dir: Path):
    """(Re)draw the figures of a run directory."""
    from ilc.report.figures import plot_all
    from ilc.runs.session import open_checked

    for p in plot_all(open_checked(run_dir, "ilc plot")):
        click.echo(str(p))


@cli.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@_errors
def report(run_dir: Path):
    """(Re)draw the figures and (re)write report.html and report.md of a run directory."""
    from ilc.report.pages import write_report
    from ilc.runs.session import open_checked

    for p in write_report(open_checked(run_dir, "ilc report")):
        click.echo(str(p))


@cli.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=Path("runs/compare"), show_default=True,
              help="Folder for the comparison figure and table.")
@_errors
def compare(run_dirs: tuple[Path, ...], out: Path):
    """Overlay the cost curves of several runs (or sweeps), with a table of final errors."""
    from ilc.report.pages import compare as compare_runs
    from ilc.sweep.report import compare_sweeps, is_sweep_dir

    sweeps = [is_sweep_dir(d) for d in run_dirs]
    if any(sweeps) and not all(sweeps):
        raise click.UsageError("compare runs with runs, or sweeps with sweeps: "
                               + ", ".join(str(d) for d, s in zip(run_dirs, sweeps) if s) + " are sweeps")
    compare_fn = compare_sweeps if all(sweeps) else compare_runs
    click.echo(str(compare_fn(list(run_dirs), out)))


# -- the machine in the loop (ilc.machine, docs/machine.md) ------------------------------------------
@cli.group()
def machine():
    """A real machine in the loop, and a virtual one to test against (docs/machine.md)."""


@machine.command("serve")
@click.argument("campaign", type=click.Path(path_type=Path))
@click.option("--endpoint", default="opc.tcp://127.0.0.1:4840/ilc", show_default=True,
              help="Where the OPC UA server listens.")
@click.option("--realtime", is_flag=True, help="Pace every shot at the cycle's duration.")
@click.option("--pki", type=click.Path(path_type=Path), default=Path("pki"), show_default=True,
              help="Folder of the certificates (made on first use): the server's and one for the workbench.")
@click.option("--si", is_flag=True, help="Publish the signals in SI units (m, Pa, 1/s) instead of mm, bar, 1/min.")
@click.option("--users-env", default=None, metavar="PREFIX",
              help="Require the user PREFIX_USER with password PREFIX_PASSWORD (from the environment).")
@_errors
def machine_serve(campaign: Path, endpoint: str, realtime: bool, pki: Path, si: bool, users_env: str | None):
    """Serve CAMPAIGN's plant FMU as a machine over OPC UA: each requested shot is a closed-loop trial.

    \b
    Examples:
      ilc machine serve campaigns/machine.yaml              # in one terminal
      ilc run campaigns/machine_opcua.yaml                   # in another
      ilc machine serve campaigns/machine.yaml --realtime --endpoint opc.tcp://127.0.0.1:4841/ilc
    """
    from ilc.machine.server import serve

    serve(campaign, endpoint, realtime=realtime, pki=pki, si=si, users_env=users_env, say=click.echo)


def main():
    import gc

    try:
        cli(prog_name="ilc")
    finally:
        # the interpreter's last collection would walk every object of the imported libraries
        # (pydantic's schemas, pandas, ...) only to free memory the process gives back anyway
        gc.freeze()


if __name__ == "__main__":
    main()
