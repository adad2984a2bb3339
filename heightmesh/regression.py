"""Regression baselines (``heightmesh regress``): mesh each DEM, compare with a baseline.

A baseline is JSON with sorted keys, one entry per "<dem as given>|<canonical options>"
holding triangles, vertices, max and RMS error. :func:`run_regression` meshes every case
and judges it (:func:`compare`); the command only prints what it returns.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field as dc_field
from typing import Any, Sequence

from .errors import InputError, shown
from .meshcheck import bound_slack

__all__ = ["METRICS", "CaseResult", "RegressionRun", "canonical_options", "case_key",
           "case_parameters", "run_case", "compare", "run_regression", "load_baseline",
           "write_baseline", "format_table"]


METRICS = ("triangles", "vertices", "max_error", "rms_error")
_READ_DEFAULTS = {"band": None, "encoding": None, "z_scale": 1.0, "cell_size": 1.0,
                  "tile": None, "region": None}


_FLOAT_KEYS = ("max_error", "target_error", "delta_d", "delta_lambda", "alpha", "tau",
               "z_scale", "cell_size")


def case_parameters(opts, read_kw: dict, region: str | None) -> dict[str, Any]:
    """Every option that shapes the mesh, defaults included (None where unset)."""
    p = asdict(opts)
    p.pop("rounds", None)
    for k in ("band", "encoding", "z_scale", "cell_size", "tile"):
        v = read_kw.get(k)
        p[k] = _READ_DEFAULTS[k] if v is None else v
    if p["tile"] is not None and not isinstance(p["tile"], str):
        p["tile"] = "/".join(str(v) for v in p["tile"])
    p["region"] = region
    for k in _FLOAT_KEYS:  # 1 and 1.0 are the same option value
        if p.get(k) is not None and not isinstance(p[k], bool):
            p[k] = float(p[k])
    return {k: p[k] for k in sorted(p)}


def canonical_options(params: dict[str, Any]) -> str:
    """"name=value,..." of the options that differ from their defaults, sorted; values as
    JSON (floats in repr form), so equal option sets give equal strings. "defaults" when
    every option is at its default."""
    from .pipeline import MeshOptions

    defaults = asdict(MeshOptions())
    defaults.pop("rounds", None)
    defaults.update(_READ_DEFAULTS)
    parts = []
    for k in sorted(params):
        v = params[k]
        if v is None or v is False:
            continue
        d = defaults.get(k)
        if d is not None and not isinstance(v, bool) and v == d:
            continue
        if v is True:
            parts.append(k)
        elif isinstance(v, float):
            parts.append(f"{k}={v!r}")
        else:
            parts.append(f"{k}={json.dumps(v, sort_keys=True)}")
    return ",".join(parts) if parts else "defaults"


def case_key(dem: str, params: dict[str, Any]) -> str:
    return f"{dem}|{canonical_options(params)}"


def run_case(dem: str, opts, read_kw: dict, region: str | None = None, *, job=None,
             job_kw: dict | None = None, crs: str | None = None) -> dict[str, Any]:
    """Mesh one DEM and return its baseline entry (plus ``bound_broken``, ``capped``,
    ``faults``).

    With ``job`` (a :class:`heightmesh.job.Job`) the run also writes what the job
    asks for (report, picture, level meshes) and runs the checker if ``job_kw`` says
    so, exactly as ``heightmesh mesh`` does.
    """
    from .job import read_job_input, run_job
    from .pipeline import mesh

    faults: list[str] = []
    if job is not None:
        _rep, result, faults = run_job(job, opts, read_kw=read_kw, region=region, crs=crs,
                                       **job_kw)
        field = result.original if result.original is not None else result.field
    else:
        field, mask = read_job_input(dem, opts, read_kw, crs, region)
        result = mesh(field, opts, region=mask)
    s = result.summary
    entry: dict[str, Any] = {
        "triangles": int(result.mesh.n_triangles),
        "vertices": int(result.mesh.n_vertices),
        "max_error": float(s["max_error"]),
        "rms_error": float(s["rms_error"]),
        "parameters": case_parameters(opts, read_kw, region),
    }
    bound = opts.max_error
    broken = bool(result.capped)
    # with --region the bound holds inside it (the contract), so that is what is judged
    held_over = s["inside"]["max_error"] if "inside" in s else entry["max_error"]
    if bound is not None and held_over > float(bound) + bound_slack(field, bound):
        broken = True  # judged as --check judges it
    return {"entry": entry, "bound_broken": broken, "capped": bool(result.capped),
            "faults": faults}


@dataclass
class CaseResult:
    key: str
    dem: str
    options: str
    now: dict[str, Any] | None
    base: dict[str, Any] | None
    status: str  # ok, changed, improved, regressed, bound, missing, new, error
    rows: list[dict[str, Any]] = dc_field(default_factory=list)
    error: str | None = None

    @property
    def failed(self) -> bool:
        return self.status in ("regressed", "bound", "missing")


def compare(key: str, dem: str, now: dict | None, base: dict | None, tolerance: float, *,
            bound_broken: bool = False, update: bool = False, error: str | None = None
            ) -> CaseResult:
    """Judge one case. A metric is worse when now > base + tolerance·|base|; better when
    now < base (any decrease). ``update``: a missing case is "new", not a failure."""
    opts = key.split("|", 1)[1] if "|" in key else ""
    if error is not None:
        return CaseResult(key, dem, opts, None, base, "error", error=error)
    rows = []
    worse = better = changed = False
    for mname in METRICS:
        n = now[mname]
        b = None if base is None else base.get(mname)
        row = {"metric": mname, "base": b, "now": n, "change": None, "status": "new"}
        if b is not None:
            diff = float(n) - float(b)
            row["change"] = (diff / abs(float(b)) if b != 0 else
                             (0.0 if diff == 0 else math.copysign(math.inf, diff)))
            slack = 1e-12 * max(1.0, abs(float(b)))  # JSON round trip of floats
            if float(n) > float(b) + tolerance * abs(float(b)) + slack:
                row["status"] = "worse"
                worse = True
            elif float(n) > float(b) + slack:
                row["status"] = "worse, within tolerance"
                changed = True
            elif float(n) < float(b) - slack:
                row["status"] = "better"
                better = True
            else:
                row["status"] = "same"
        rows.append(row)
    if bound_broken and (base is not None or update):
        status = "bound"  # an absolute check: it fails with --update too
    elif base is None:
        status = "new" if update else "missing"
    elif worse:
        status = "regressed"
    elif better:
        status = "improved"
    elif changed:
        status = "changed"
    else:
        status = "ok"
    return CaseResult(key, dem, opts, now, base, status, rows)


@dataclass
class RegressionRun:
    """What :func:`run_regression` found: one result per case, and how the run ends."""

    results: list[CaseResult]
    tolerance: float
    update: bool
    error_code: int = 0  # the highest exit code of a case that could not run (3, 4, ...)
    faults: list[str] = dc_field(default_factory=list)  # --check faults, one line per case
    written: int = 0  # with update: cases written to the baseline
    kept: int = 0  # with update: other cases kept

    @property
    def failed(self) -> list[CaseResult]:
        """Failed cases; with ``update`` only an absolute check (the bound) can fail."""
        return [r for r in self.results if r.failed and (not self.update or r.status == "bound")]

    @property
    def improved(self) -> bool:
        return any(r.status == "improved" for r in self.results)

    def failure(self) -> str | None:
        """The one-line reason the run fails a check (exit 1), or None."""
        if self.faults:
            more = f" (and {len(self.faults) - 1} more)" if len(self.faults) > 1 else ""
            return f"regress: {self.faults[0]}{more}"
        failed = self.failed
        if not failed:
            return None
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        return (f"regress: {len(failed)} of {len(self.results)} case(s) failed: "
                f"{shown(failed[0].dem)}: {_why(failed[0])}{more}")


def _why(r: CaseResult) -> str:
    if r.status == "missing":
        return "not in the baseline"
    if r.status == "bound":
        return "broke its --max-error bound"
    worse = []
    for row in r.rows:
        if row["status"] != "worse" or row["change"] is None:
            continue
        worse.append(f"{row['metric']} {row['change'] * 100:+.2f}%" if math.isfinite(row["change"])
                     else f"{row['metric']} grew from 0")
    return ", ".join(worse)


def run_regression(dems: Sequence[str], baseline: str, opts, *, read_kw: dict,
                   region: str | None = None, crs: str | None = None, tolerance: float = 0.02,
                   update: bool = False, jobs: dict[str, Any] | None = None,
                   job_kw: dict | None = None, on_error=None) -> RegressionRun:
    """Mesh every DEM once per option set, judge it against ``baseline``, and with
    ``update`` write the current figures into it (other entries are kept).

    ``jobs`` maps a DEM to the :class:`~heightmesh.job.Job` of its side outputs
    (report, picture, level meshes), run with ``job_kw`` as ``heightmesh mesh``
    runs them. ``on_error(message)`` hears each case that could not run or whose
    ``--check`` failed, as it happens.
    """
    from .errors import HeightmeshError

    base = load_baseline(baseline, missing_ok=update)  # malformed → exit 3 before meshing
    params = case_parameters(opts, read_kw, region)
    run = RegressionRun([], tolerance, update)
    fresh: dict[str, dict] = {}
    seen = set()
    for dem in dems:
        key = case_key(dem, params)
        if key in seen:
            continue
        seen.add(key)
        try:
            case = run_case(dem, opts, read_kw, region, crs=crs,
                            job=jobs.get(dem) if jobs else None, job_kw=job_kw)
        except (HeightmeshError, ValueError) as err:
            if isinstance(err, HeightmeshError):
                msg, code = (shown(str(err)) if str(err) else type(err).__name__,
                             err.exit_code)
            else:  # e.g. the region does not fit the raster
                msg, code = f"{shown(dem)}: {' '.join(str(err).split())}", 3
            run.results.append(compare(key, dem, None, base.get(key), tolerance, error=msg))
            run.error_code = max(run.error_code, code)
            if on_error:
                on_error(msg)
            continue
        fresh[key] = case["entry"]
        run.results.append(compare(key, dem, case["entry"], base.get(key), tolerance,
                                   bound_broken=case["bound_broken"], update=update))
        if case["faults"]:
            run.faults.append(f"{shown(dem)}: --check found {len(case['faults'])} fault(s): "
                              f"{case['faults'][0]}")
            if on_error:
                on_error(run.faults[-1])
    if update:
        merged = dict(base)
        merged.update(fresh)
        write_baseline(baseline, merged)
        run.written, run.kept = len(fresh), len(merged) - len(fresh)
    return run


def _check_entry(path, key, entry) -> None:
    if not isinstance(entry, dict):
        raise InputError(f"{path}: malformed baseline: entry {key!r} is not an object")
    for m in METRICS:
        v = entry.get(m)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v < 0:
            raise InputError(f"{path}: malformed baseline: entry {key!r} has no valid "
                             f"{m!r} (a number >= 0), found {v!r}")


def load_baseline(path, *, missing_ok: bool = False) -> dict[str, dict]:
    """The baseline's entries; InputError (exit 3) for a missing (unless ``missing_ok``),
    unreadable or malformed file."""
    name = os.fspath(path)
    label = shown(name)
    if not os.path.exists(name):
        if missing_ok:
            return {}
        raise InputError(f"{label}: baseline not found (run with --update to create it)")
    try:
        with open(name, "rb") as fh:
            data = fh.read()
    except OSError as err:
        raise InputError(f"{label}: cannot read the baseline: {err.strerror or err}") from err
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        msg = " ".join(str(err).split())
        raise InputError(f"{label}: malformed baseline: not JSON ({msg})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{label}: malformed baseline: expected a JSON object of cases, "
                         f"found {type(obj).__name__}")
    for k, v in obj.items():
        _check_entry(label, k, v)
    return obj


def write_baseline(path, entries: dict[str, dict]) -> None:
    """Write the baseline atomically: JSON, sorted keys, no NaN."""
    from .writers import atomic_write_bytes

    text = json.dumps(entries, sort_keys=True, indent=2, allow_nan=False) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def _num(v, metric) -> str:
    if v is None:
        return "-"
    if metric in ("triangles", "vertices"):
        return f"{int(v):,}"
    return f"{float(v):.6g}"


def _pct(change) -> str:
    if change is None:
        return "-"
    if math.isinf(change):
        return "+inf" if change > 0 else "-inf"
    return f"{change * 100:+.2f}%"


STATUS_TEXT = {
    "ok": "ok",
    "changed": "ok (changed within tolerance)",
    "improved": "improved",
    "regressed": "REGRESSED",
    "bound": "FAILED: broke its --max-error bound",
    "missing": "FAILED: not in the baseline",
    "new": "new (written)",
    "error": "ERROR",
}


def format_table(results: Sequence[CaseResult], tolerance: float) -> str:
    """One block per case: a row per metric (baseline → now, relative change, status)."""
    lines = []
    w = max([len(shown(r.dem)) for r in results] + [3])
    header = (f"{'dem':{w}s}  {'metric':10s} {'baseline':>12s}    {'now':>12s} "
              f"{'change':>9s}  status")
    lines.append(header)
    lines.append("-" * len(header))
    for r in results:
        if r.status == "error":
            lines.append(f"{shown(r.dem):{w}s}  {'':10s} {'':>12s}    {'':>12s} {'':>9s}  "
                         f"ERROR: {shown(r.error)}")
            continue
        for row in r.rows:
            lines.append(f"{shown(r.dem):{w}s}  {row['metric']:10s} {_num(row['base'], row['metric']):>12s}"
                         f" -> {_num(row['now'], row['metric']):>12s} {_pct(row['change']):>9s}"
                         f"  {row['status']}")
        lines.append(f"{shown(r.dem):{w}s}  [{shown(r.options)}]  => {STATUS_TEXT[r.status]}")
    n_fail = sum(1 for r in results if r.failed)
    n_err = sum(1 for r in results if r.status == "error")
    n_imp = sum(1 for r in results if r.status == "improved")
    lines.append(f"{len(results)} case(s), tolerance {tolerance:g}: {n_fail} failed, "
                 f"{n_imp} improved, {n_err} error(s)")
    return "\n".join(lines)
