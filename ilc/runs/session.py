"""Opening a run: from a campaign file (or a run directory) to a running campaign, one way for every face.

The CLI (:mod:`ilc.cli`), the Python API (:mod:`ilc.api`) and the sweeps'
variants (:mod:`ilc.sweep.execute`) start, resume and branch runs through
these functions, so each does the same steps in the same order:

* :func:`prepare` -- a campaign file resolved once, the project's FMU built
  if it needs it, checked against its FMU as ``ilc validate`` checks it;
* :func:`start` -- a prepared campaign run in memory or into a new run directory;
* :func:`create_store` -- a new run directory with the FMUs' and the campaign's
  sha256 in ``meta.json`` (what a resume checks);
* :func:`resume` / :func:`branch` -- a run directory continued as it is, or
  with its edited campaign as a new run.

The cycles themselves are :func:`ilc.runs.runner.run_campaign`'s.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

from ilc.campaign import Campaign, validate_campaign
from ilc.errors import CampaignError, RunError
from ilc.runs import outcome as outcomes
from ilc.runs.runner import RunResult, run_campaign
from ilc.runs.store import RunStore, StoreOptions, sha256_file


def fmu_paths(campaign: Campaign) -> list[Path]:
    """The FMUs a campaign runs: the plant's, and the model's if it is another."""
    if campaign.plant.kind != "fmu":  # machine in the loop: the model is the only FMU
        return [Path(campaign.model.fmu)]
    paths = [Path(campaign.plant.fmu)]
    if campaign.model.fmu != campaign.plant.fmu:
        paths.append(Path(campaign.model.fmu))
    return paths


def ensure_default_fmu(campaign: Campaign) -> None:
    """Build the project's FMU if the campaign uses it (a no-op when it is up to date)."""
    from ilc import paths
    from ilc.export import build_fmu

    if any(Path(p).resolve() == paths.DEFAULT_FMU.resolve() for p in fmu_paths(campaign)):
        build_fmu(paths.DEFAULT_PACKAGE, paths.DEFAULT_MODEL, paths.DEFAULT_FMU)


def prepare(path: Path | str, overrides: dict | None = None) -> Campaign:
    """A campaign file resolved once, the project's FMU built if it needs it, and checked as
    ``ilc validate`` checks it (the FMU's names too): every problem at once, a :class:`CampaignError`."""
    from ilc.campaign import display_path

    checked = validate_campaign(path, check_fmu=True, overrides=overrides, before_fmu_check=ensure_default_fmu)
    if checked or checked.campaign is None:
        raise CampaignError(display_path(Path(path).resolve()), list(checked))
    return checked.campaign


def start(campaign: Campaign, cycles: int | None = None, out: Path | None = None, in_memory: bool = False,
          on_cycle=None, meta: dict | None = None) -> RunResult:
    """Run a prepared ``campaign`` (``cycles``: ``--cycles``) in memory, or into a new run directory
    (``out``, or ``runs/<name>/<time>``); the result's expectations are judged against the cycles the
    campaign asks for (``planned_cycles``).  ``meta`` adds to meta.json (how the run was asked for)."""
    planned = campaign.ilc.cycles     # what the campaign's expectations were written for
    if cycles:
        campaign = with_cycles(campaign, cycles)
    result = (run_campaign(campaign, None, on_cycle=on_cycle) if in_memory
              else run_new(campaign, out, on_cycle=on_cycle, planned_cycles=planned, meta=meta))
    return replace(result, planned_cycles=planned)


def with_cycles(campaign: Campaign, cycles: int) -> Campaign:
    """``campaign`` with ``ilc.cycles`` replaced (``--cycles``, ``ilc.run(cycles=...)``)."""
    if not (isinstance(cycles, int) and cycles >= 1):
        raise RunError(f"cycles: expected a whole number >= 1, found {cycles!r}")
    return campaign.model_copy(update={"ilc": campaign.ilc.model_copy(update={"cycles": cycles})})


def run_new(campaign: Campaign, out: Path | None = None, on_cycle=None,
            planned_cycles: int | None = None, meta: dict | None = None) -> RunResult:
    """Run ``campaign`` into a new run directory; if it fails before its first cycle is stored (the
    FMU does not load, ...), the directory is removed again: no run folder without a cycle."""
    import shutil

    existed = out is not None and Path(out).is_dir()       # an empty folder the user gave: keep it
    store = create_store(campaign, out, planned_cycles=planned_cycles, meta=meta)
    try:
        return run_campaign(campaign, store, on_cycle=on_cycle)
    except BaseException:
        if store.completed_cycles() == 0:
            for f in ([*store.path.iterdir()] if existed else [store.path]):
                shutil.rmtree(f, ignore_errors=True) if f.is_dir() else f.unlink(missing_ok=True)
        raise


def create_store(campaign: Campaign, out: Path | None = None, planned_cycles: int | None = None,
                 meta: dict | None = None, options: StoreOptions | None = None) -> RunStore:
    """A new run directory for ``campaign`` (``out``, or ``./runs/<name>/<time>``); ``meta`` adds to meta.json.

    ``planned_cycles``: the cycles the campaign file asks for, when ``campaign``
    runs fewer (``--cycles``); kept in ``meta.json`` so that a resumed or
    reopened run judges its expectations as the first one did.  ``options``:
    what the run keeps (default: the campaign's ``store:``).
    """
    from ilc.paths import runs_dir

    meta = {"fmu_sha256": {str(p): sha256_file(p) for p in fmu_paths(campaign)},
            "campaign_sha256": campaign_digest(campaign), "resolved": _comparable(campaign), **(meta or {})}
    if planned_cycles is not None:
        meta["planned_cycles"] = int(planned_cycles)
    return RunStore.create(runs_dir(), campaign.name, campaign.model_dump(mode="json"), meta, run_dir=out,
                           options=options if options is not None else StoreOptions.of(campaign))


def _comparable(campaign: Campaign) -> dict:
    """The resolved campaign as plain JSON values, without ``ilc.cycles`` (a resume may extend a run)."""
    d = campaign.model_dump(mode="json")
    d["ilc"] = {k: v for k, v in d["ilc"].items() if k != "cycles"}
    return d


def campaign_digest(campaign: Campaign) -> str:
    """sha256 of everything a run's results depend on in its campaign (all but ``ilc.cycles``)."""
    text = json.dumps(_comparable(campaign), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _changes(old: object, new: object, at: str = "") -> list[str]:
    """``key: old -> new`` for each leaf that differs (at most a few)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            key = f"{at}.{k}" if at else str(k)
            if k not in old or k not in new:
                out.append(f"{key}: {'added' if k not in old else 'removed'}")
            else:
                out += _changes(old[k], new[k], key)
        return out
    return [] if old == new else [f"{at}: {old!r} -> {new!r}"[:120]]


#: the member tags pydantic puts into an error's location inside a union
_TYPE_TAGS = ("float", "int", "str", "bool", "none", "dict", "list", "tuple")


def open_checked(run_dir: Path, purpose: str) -> RunStore:
    """A run directory opened as :meth:`RunStore.open` does (every file against its checksum), with its
    ``campaign.yaml`` checked against the digest ``meta.json`` recorded, as a resume checks it: for
    ``check``, ``report``, ``plot`` and ``compare``, which would otherwise judge or label the results
    by a campaign they were not run with.  ``purpose`` names the command in the refusal."""
    store = RunStore.open(run_dir)
    if store.meta.get("campaign_sha256") is not None:     # a run the runner made (not a store of other data)
        checked_campaign(store, purpose)
    return store


def checked_campaign(store: RunStore, purpose: str | None = None) -> Campaign:
    """The run's campaign, refused if campaign.yaml is no longer what the run started with
    (``purpose``: the command that reads it, if not a resume)."""
    import pydantic

    path = store.path / "campaign.yaml"
    try:
        campaign = Campaign.model_validate(dict(store.resolved))
    except (pydantic.ValidationError, ValueError, TypeError) as exc:
        first = exc.errors()[0] if isinstance(exc, pydantic.ValidationError) else None
        # the key path without pydantic's union-member tags (ilc.eta.float -> ilc.eta)
        loc = [str(x) for x in first["loc"] if not (isinstance(x, str) and (x in _TYPE_TAGS or "[" in x))] \
            if first else []
        what = (f"{'.'.join(loc)}: {first['msg']}" if first else str(exc))
        raise RunError(f"{path}: expected the resolved campaign the run was started with, found an edited "
                       f"file that no longer reads ({what}); restore it, or start a new run with "
                       "`ilc run CAMPAIGN`") from None
    recorded = store.meta.get("campaign_sha256")
    if recorded is not None and campaign_digest(campaign) != recorded:
        changed = _changes(store.meta.get("resolved") or {}, _comparable(campaign))
        if purpose is not None:
            raise RunError(f"{path}: edited after the run started ({'; '.join(changed[:3]) or 'content differs'}"
                           f"{'; ...' if len(changed) > 3 else ''}); {purpose} would judge the cycles by a campaign "
                           "they were not run with. Restore the file, or run the edited campaign anew "
                           "(`ilc run FILE`, or `ilc run --resume DIR --branch`)")
        raise RunError(f"{path}: edited after the run started ({'; '.join(changed[:3]) or 'content differs'}"
                       f"{'; ...' if len(changed) > 3 else ''}); a resume continues the same campaign, so the "
                       "results would silently mix two campaigns. Restore the file, continue the edited "
                       "campaign as a new run from these cycles (`--resume DIR --branch`), or start a new "
                       "run with it (`ilc run FILE`)")
    return campaign


def branch(run_dir: Path, out: Path | None = None, cycles: int | None = None, on_cycle=None) -> RunResult:
    """Continue a run with its *edited* ``campaign.yaml`` as a new run directory.

    The new directory (``out``, or ``runs/<name>/<time>``) starts with copies
    of the old run's completed cycles, their summary rows and feedforwards,
    and continues with the edited settings; its ``meta.json`` says where it
    branched from (``branched_from``).  The old directory is not written to.
    What a resume refuses for other reasons (a failed or diverged last cycle,
    too few ``--cycles``) is refused here too.
    """
    import pydantic

    old = RunStore.open(run_dir)
    try:
        campaign = Campaign.model_validate(dict(old.resolved))
    except (pydantic.ValidationError, ValueError, TypeError):
        checked_campaign(old)            # words the same refusal
        raise
    if old.options.lean:
        raise RunError(f"{old.path}: a lean run (store.trajectories: {old.options.to_dict()['trajectories']}) "
                       "does not keep every cycle, so it cannot be branched; run the edited campaign anew")
    done = old.completed_cycles()
    if cycles:
        campaign = with_cycles(campaign, cycles)
    if campaign.ilc.cycles <= done:
        raise RunError(f"{old.path}: {campaign.ilc.cycles} cycles asked for, {done} are complete; give "
                       f"--cycles N with N > {done} to branch")
    _refuse_stopped(old, campaign)
    ensure_default_fmu(campaign)
    new = create_store(campaign, out, meta={"branched_from": {"run": str(old.path), "after_cycle": done,
                                                              "campaign_sha256": old.meta.get("campaign_sha256")}})
    _, rows = old._rows()
    for j, row in enumerate(rows, start=1):       # the old cycles, as they were (text cells kept exactly)
        nxt = old.load_feedforward(j + 1) if old.has_feedforward(j + 1) else None
        new.write_cycle(j, old.load_cycle(j), {k: v for k, v in row.items()
                                               if k not in ("cycle", "cycle_sha256", "u_ff_sha256")}, nxt)
    return run_campaign(campaign, new, on_cycle=on_cycle)


def _refuse_stopped(store: RunStore, campaign: Campaign) -> None:
    """A run that stopped because a trial failed, a learning step failed or learning diverged is not
    continued (see :func:`resume`): what the runner recorded (:func:`ilc.runs.outcome.recorded`) says."""
    done = store.completed_cycles()
    if not done:
        return
    outcome = outcomes.recorded(store.meta, store.summary())
    if outcome.continuable:
        return
    if outcome.status == outcomes.DIVERGED:
        raise RunError(f"{store.path}: the run stopped at cycle {outcome.cycle or done} because learning "
                       f"diverged ({outcome.message}); a resume would carry on past the divergence. Start a new "
                       "run with a lower ilc.eta or a higher ilc.q_u")
    raise RunError(f"{store.path}: the run stopped at cycle {outcome.cycle or done} ({outcome.status}: "
                   f"{outcome.message}); a resume would carry on from a cycle that has no learned feedforward. "
                   "Start a new run (`ilc run CAMPAIGN`)")


def resume(run_dir: Path, cycles: int | None = None, on_cycle=None) -> RunResult:
    """Continue an interrupted run from its directory (its resolved campaign and completed cycles).

    Refused, with what changed, when ``campaign.yaml`` or an FMU differs from
    what the run started with (``meta.json`` records their sha256), when
    ``cycles`` would not extend the run, and when the run stopped because
    learning diverged.
    """
    store = RunStore.open(run_dir)
    campaign = checked_campaign(store)
    done = store.completed_cycles()
    total = cycles or campaign.ilc.cycles
    if total <= done:
        ask = f"--cycles {cycles}" if cycles else f"ilc.cycles = {campaign.ilc.cycles}"
        raise RunError(f"{store.path}: {ask} asks for {total} cycles, but {done} are complete; nothing to "
                       f"resume: give --cycles N with N > {done} to extend the run")
    if cycles:
        campaign = with_cycles(campaign, cycles)
    ensure_default_fmu(campaign)
    for fmu, sha in (store.meta.get("fmu_sha256") or {}).items():
        now = sha256_file(Path(fmu)) if Path(fmu).is_file() else None
        if now != sha:
            found = f"sha256 {now[:12]}..." if now else "no file"
            raise RunError(f"{fmu}: expected the FMU the run started with (sha256 {sha[:12]}...), found {found}; "
                           "a resume with another FMU would mix two machines in one run. Restore it, or "
                           "start a new run (`ilc run CAMPAIGN`)")
    _refuse_stopped(store, campaign)
    return replace(run_campaign(campaign, store, on_cycle=on_cycle),
                   planned_cycles=store.meta.get("planned_cycles"))
