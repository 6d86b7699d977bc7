"""A sweep's table: one row per job, streamed to `sweep.csv` and `sweep.jsonl` as jobs finish, sorted by job at
the end; `--resume` reads it back; the progress bar; the summary per cell (mean, p95 and max spread).

A row: `job` (its number, the key), `name`, every parameter (mission/sweep/spec.PARAMS, resolved against the base
mission), the metrics (`arrived_all`, `spread_s` and `mean_arrival_s` at the smallest radius, then both at every
radius of the mission, in its order: `spread_s@1`, `mean_arrival_s@1`, `spread_s@0.5`, ... (the radius as
metrics.json's key; the smallest radius's pair repeats `spread_s` and `mean_arrival_s`), `sim_time_s`,
`flight_wall_s` the flight loop's own wall time, `failures` the mission's, and the inner loop's over the flight,
the worst UAV's: `attitude_error_rms_deg`, `max_tilt_deg`, `motor_saturation_fraction` (empty for the ideal
loop)), `error` (the job raised: its exception, metrics empty), `wall_s` (the job's wall time on its worker),
`worker` (Dask worker address), `pid`.
Every job of a sweep has the base mission's radii (no sweep parameter changes them), so the columns are the same
for every row.
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from mission.analysis.metrics import radius_key
from mission.spec.schema import MissionError
from mission.sweep.spec import OPTIONAL_PARAMS, PARAMS

METRICS = ("arrived_all", "spread_s", "mean_arrival_s", "sim_time_s", "flight_wall_s", "failures")
# a sweep with the inner-loop axis (mission/sweep/spec.py uses_inner_loop): the loop's numbers over the flight,
# per UAV in metrics.json, the row the worst UAV's; after `failures`
INNER_LOOP_METRICS = ("attitude_error_rms_deg", "max_tilt_deg", "motor_saturation_fraction")
WHERE = ("error", "wall_s", "worker", "pid")
FIELDS = ["job", "name", *PARAMS, *METRICS, *WHERE]  # the columns without the per-radius ones (sweep.json's runs)
RUN_DEPENDENT = ("flight_wall_s", "wall_s", "worker", "pid")  # what differs between two runs of one sweep


def spread_column(radius: float | str) -> str:
    """`spread_s@0.5`: the spread at that radius (s)."""
    return f"spread_s@{radius if isinstance(radius, str) else radius_key(radius)}"


def arrival_column(radius: float | str) -> str:
    """`mean_arrival_s@0.5`: the mean arrival at that radius (s after the start)."""
    return f"mean_arrival_s@{radius if isinstance(radius, str) else radius_key(radius)}"


def radius_columns(radii: tuple[float, ...] | list[float]) -> list[str]:
    """The per-radius columns, radius by radius in the mission's order."""
    return [c for r in radii for c in (spread_column(r), arrival_column(r))]


def fields(radii: tuple[float, ...] | list[float] = (), inner_loop: bool = False) -> list[str]:
    """The table's columns for a sweep whose missions have these radii (`inner_loop`: with the inner-loop axis)."""
    inner = (OPTIONAL_PARAMS, INNER_LOOP_METRICS) if inner_loop else ((), ())
    return ["job", "name", *PARAMS, *inner[0], *METRICS[:3], *radius_columns(radii), *METRICS[3:], *inner[1],
            *WHERE]


def metric_values(metrics: dict | None, radii: tuple[float, ...] | list[float] = (),
                  inner_loop: bool = False) -> dict[str, Any]:
    """The row's metrics from a run's metrics (None: the job failed, nothing measured); `radii`: the sweep's, one
    spread and one mean arrival column each; `inner_loop`: the inner loop's, the worst UAV's."""
    keys = [radius_key(r) for r in radii]
    inner = INNER_LOOP_METRICS if inner_loop else ()
    if metrics is None:
        return {"arrived_all": False, "spread_s": None, "mean_arrival_s": None,
                **dict.fromkeys(radius_columns(keys)), "sim_time_s": None, "flight_wall_s": None, "failures": "",
                **dict.fromkeys(inner)}
    own = metrics.get("radii_m") or []
    key = radius_key(min(own)) if own else None
    spread, mean = metrics.get("spread_s") or {}, metrics.get("mean_arrival_s") or {}
    at_radii = {}
    for k in keys:
        at_radii[spread_column(k)], at_radii[arrival_column(k)] = spread.get(k), mean.get(k)
    return {"arrived_all": bool(metrics.get("arrived_all")),
            "spread_s": spread.get(key) if key else None,
            "mean_arrival_s": mean.get(key) if key else None, **at_radii,
            "sim_time_s": metrics.get("sim_time_s"), "flight_wall_s": metrics.get("wall_time_s"),
            "failures": "; ".join(metrics.get("failures") or []),
            **{k: _worst(metrics.get(k)) for k in inner}}


def _worst(per_uav: dict | None) -> float | None:
    """The largest of a per-UAV metric (None when absent or never measured)."""
    vals = [v for v in (per_uav or {}).values() if v is not None]
    return max(vals) if vals else None


def make_row(job: int, name: str, params: dict[str, Any], outcome: dict[str, Any],
             radii: tuple[float, ...] | list[float] = ()) -> dict[str, Any]:
    """One row from a job's resolved parameters and what its worker returned (mission/sweep/engine.run_chunk),
    with the spread and mean arrival at each of `radii` (and the inner loop's metrics when its parameters have
    the inner loop)."""
    row = {"job": job, "name": name, **params,
           **metric_values(outcome["metrics"], radii, "inner_loop" in params)}
    row.update({k: outcome[k] for k in WHERE})
    return row


class TableWriter:
    """Appends rows to sweep.csv and sweep.jsonl, flushed one by one (a Ctrl-C or a crash keeps every row
    written); `finish` rewrites both sorted by job. `radii`: the sweep's, whose columns the CSV has (a row
    read back from an older table without them shows them empty)."""

    def __init__(self, out: Path, rows: list[dict[str, Any]], radii: tuple[float, ...] | list[float] = (),
                 inner_loop: bool = False) -> None:
        self.out = out
        self.csv_path, self.jsonl_path = out / "sweep.csv", out / "sweep.jsonl"
        self.fields = fields(radii, inner_loop)
        self.rows = {r["job"]: r for r in rows}
        self._rewrite()
        self._csv_fh = open(self.csv_path, "a", newline="")
        self._jsonl_fh = open(self.jsonl_path, "a")
        self._csv = csv.DictWriter(self._csv_fh, fieldnames=self.fields)

    def _rewrite(self) -> None:
        """Both tables from the rows held, sorted by job (written aside, then renamed over)."""
        rows = [self.rows[k] for k in sorted(self.rows)]
        for path, write in ((self.csv_path, _write_csv), (self.jsonl_path, _write_jsonl)):
            tmp = path.with_suffix(path.suffix + ".tmp")
            with open(tmp, "w", newline="") as fh:
                write(fh, rows, self.fields)
            os.replace(tmp, path)

    def write(self, row: dict[str, Any]) -> None:
        """One more row, on disk at once."""
        self.rows[row["job"]] = row
        self._csv.writerow({k: row.get(k) for k in self.fields})
        self._jsonl_fh.write(json.dumps(row) + "\n")
        self._csv_fh.flush()
        self._jsonl_fh.flush()

    def finish(self) -> list[dict[str, Any]]:
        """Close, rewrite sorted by job (the same table whatever the order of completion); the rows."""
        self._csv_fh.close()
        self._jsonl_fh.close()
        self._rewrite()
        return [self.rows[k] for k in sorted(self.rows)]


def _write_csv(fh: TextIO, rows: list[dict[str, Any]], columns: list[str]) -> None:
    w = csv.DictWriter(fh, fieldnames=columns)
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k) for k in columns})


def _write_jsonl(fh: TextIO, rows: list[dict[str, Any]], columns: list[str]) -> None:
    for r in rows:
        fh.write(json.dumps(r) + "\n")


def read_done(out: Path, expected: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    """`--resume`: the rows of sweep.jsonl that need no rerun (a row with an error is flown again). `expected`
    maps job -> its row's parameters; a row whose parameters differ means another sweep: a MissionError."""
    path = out / "sweep.jsonl"
    if not path.exists():
        return []
    done = {}
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue  # a line cut short when the sweep was killed
        k = row.get("job") if isinstance(row, dict) else None
        if k not in expected:
            raise MissionError(f"{path}: job {k!r} is not in this sweep; use another --out or drop --resume")
        theirs = {p: row.get(p) for p in expected[k]}
        if theirs != expected[k]:
            raise MissionError(f"{path}: job {k} has other parameters than this sweep's ({theirs} vs "
                               f"{expected[k]}); use another --out or drop --resume")
        if not row.get("error"):
            done[k] = row
    return [done[k] for k in sorted(done)]


class ProgressBar:
    """Jobs done, failed, elapsed and ETA on stderr: redrawn on a terminal, a line every 2 s otherwise."""

    def __init__(self, total: int, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.total, self.stream, self.width = total, stream, width
        self.done = 0
        self.failed = 0
        self.start_mono_s = time.monotonic()
        self.tty = stream.isatty()
        self._last_print_s = -1.0

    def update(self, ok: bool) -> None:
        """One more job finished (`ok`: every UAV arrived, no error)."""
        self.done += 1
        self.failed += 0 if ok else 1
        now_s = time.monotonic()
        if not self.tty and self.done < self.total and now_s - self._last_print_s < 2.0:
            return  # not a terminal: a line every 2 s at most
        self._last_print_s = now_s
        elapsed_s = now_s - self.start_mono_s
        eta_s = elapsed_s / self.done * (self.total - self.done)
        fill = round(self.width * self.done / max(1, self.total))
        failed = f", {self.failed} not arrived or failed" if self.failed else ""
        text = (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} runs{failed}  "
                f"{elapsed_s:.0f} s elapsed, eta {eta_s:.0f} s")
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar's line on a terminal."""
        if self.tty:
            print(file=self.stream, flush=True)


def p95(xs: list[float]) -> float:
    """The 95th percentile, linear between order statistics (statistics.quantiles, inclusive); one value: it."""
    return xs[0] if len(xs) == 1 else statistics.quantiles(xs, n=20, method="inclusive")[18]


def summarize(rows: list[dict[str, Any]], cell_axes: list[str], radius: float | str | None = None
              ) -> list[dict[str, Any]]:
    """One summary per cell (the values of `cell_axes`), in order of first appearance: runs, arrived, errors,
    spread mean / median / p95 / max (ms), mean arrival and its sd, and simulated per wall second per job; at the
    smallest radius (`spread_s`, `mean_arrival_s`), or at `radius` (its columns)."""
    spread_col, arrival_col = ("spread_s", "mean_arrival_s") if radius is None else (
        spread_column(radius), arrival_column(radius))
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[a] for a in cell_axes), []).append(r)
    out = []
    for cell, rs in groups.items():
        sp = [r[spread_col] for r in rs if r.get(spread_col) is not None]
        ma = [r[arrival_col] for r in rs if r.get(arrival_col) is not None]
        sim = sum(r["sim_time_s"] or 0.0 for r in rs)
        wall = sum(r["wall_s"] or 0.0 for r in rs)
        out.append({**dict(zip(cell_axes, cell)), "runs": len(rs), "arrived": sum(bool(r["arrived_all"]) for r in rs),
                    "errors": sum(bool(r["error"]) for r in rs),
                    "spread_mean_ms": statistics.mean(sp) * 1e3 if sp else None,
                    "spread_median_ms": statistics.median(sp) * 1e3 if sp else None,
                    "spread_p95_ms": p95(sp) * 1e3 if sp else None, "spread_max_ms": max(sp) * 1e3 if sp else None,
                    "mean_arrival_s": statistics.mean(ma) if ma else None,
                    "mean_arrival_sd_s": statistics.stdev(ma) if len(ma) > 1 else None,
                    "sim_s_per_wall_s_per_job": sim / wall if wall > 0 else None})
    return out


def _f(x: float | None, spec: str) -> str:
    """A number of the table, "-" when missing or not finite."""
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _cell_text(axis: str, v: Any) -> str:
    if axis == "protocol":
        return "yes" if v else "no"
    return "-" if v is None or v == "" else format(v, "g") if isinstance(v, float) else str(v)


def summary_table(summary: list[dict[str, Any]], cell_axes: list[str], radius: str) -> str:
    """The printed table of the summaries: the cell's values, then the numbers."""
    widths = {a: max([6 if a == "law" else len(a), *(len(_cell_text(a, s[a])) for s in summary)]) for a in cell_axes}
    head = " ".join(f"{a:{widths[a]}s}" for a in cell_axes)
    lines = [f"{head} {'runs':>4s} {'arrived':>7s} {'spread@' + radius + ' m mean':>19s} "
             f"{'median':>9s} {'p95':>9s} {'max':>9s} {'mean arrival':>13s} {'sd':>7s}"]
    for s in summary:
        cell = " ".join(f"{_cell_text(a, s[a]):{widths[a]}s}" for a in cell_axes)
        errors = f"  {s['errors']} failed" if s["errors"] else ""
        lines.append(
            f"{cell} {s['runs']:4d} {s['arrived']:7d} {_f(s['spread_mean_ms'], '.2f') + ' ms':>19s} "
            f"{_f(s['spread_median_ms'], '.2f') + ' ms':>9s} {_f(s['spread_p95_ms'], '.2f') + ' ms':>9s} "
            f"{_f(s['spread_max_ms'], '.2f') + ' ms':>9s} {_f(s['mean_arrival_s'], '.3f') + ' s':>13s} "
            f"{_f(s['mean_arrival_sd_s'], '.3f'):>7s}{errors}")
    return "\n".join(lines)


def summary_tables(by_radius: dict[str, list[dict[str, Any]]], cell_axes: list[str], smallest: str) -> str:
    """The printed summary: the smallest radius's table first (as it always was), then one per other radius of
    the mission, in its order."""
    tables = [summary_table(by_radius[smallest], cell_axes, smallest)]
    tables += [summary_table(s, cell_axes, r) for r, s in by_radius.items() if r != smallest]
    return "\n\n".join(tables)
