"""The leaderboard's tables and plots: per-seed results → ranked rows → ``leaderboard.md``,
``leaderboard.json`` and ``plots/`` (see :mod:`optistate_env.study.leaderboard`).

Ranking. **Open loop**, per scenario: by the ATE (unaligned, m), the mean over the scenario's
seeds; overall: by the mean of an estimator's ranks over the scenarios (a failure counts as the
last rank), ties by the mean ATE. **Closed loop**, per scenario and overall: by the number of
falls, then the velocity-tracking RMSE (mean of vx, vy, yaw rate, over the seeds); ``truth`` is
the reference row, shown first and not ranked. A failure (the estimator raised or returned
non-finite values in any seed) is listed below the ranked rows with its reason. A log scenario
(an imported robot log) is ranked in the open loop like the others; its closed loop is skipped
(:data:`LOG_CLOSED_LOOP`), so it is left out of the overall closed-loop table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.estimators import EstimatorSpec
from optistate_env.metrics import STATE_NAMES, TRAJECTORY_COLUMNS
from optistate_env.study.report import versions_doc

__all__ = [
    "LOG_CLOSED_LOOP",
    "leaderboard_doc",
    "leaderboard_markdown",
    "write_json",
    "write_leaderboard",
]


LOG_CLOSED_LOOP = ("skipped: the closed loop is impossible on a log (no simulation to feed the "
                   "estimate back into)")  # fmt: skip


def write_json(path: Path, doc: Any) -> None:
    """``doc`` as JSON at ``path``, written whole or not at all (a temporary file renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_json_default, allow_nan=True))
    tmp.replace(path)


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _finite_mean(values: Iterable[Any]) -> float:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(np.mean(v)) if v else float("nan")


def _reasons(runs: list[dict[str, Any]]) -> str:
    return "; ".join(f"seed {r['seed']}: {r['reason']}" for r in runs if r["status"] != "ok")


def _open_row(label: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    runs = sorted(runs, key=lambda r: r["seed"])
    row: dict[str, Any] = {"estimator": label, "seeds": [r["seed"] for r in runs]}
    if not runs:
        return row | {"status": "failed", "reason": "no result"}
    if any(r["status"] != "ok" for r in runs):
        return row | {"status": "failed", "reason": _reasons(runs)}
    ms = [r["metrics"] for r in runs]
    row["status"] = "ok"
    for c in TRAJECTORY_COLUMNS:
        row[c] = _finite_mean(m[c] for m in ms)
    ates = [m["ate_m"] for m in ms]
    row["ate_std_m"] = float(np.std(ates)) if len(ates) > 1 else 0.0
    row["distance_h_m"] = _finite_mean(m["distance_h_m"] for m in ms)
    row["rmse"] = {k: _finite_mean(m["rmse"][k] for m in ms) for k in [*STATE_NAMES, "mean"]}
    notes = sorted({f"seed {r['seed']}: {n}" for r in runs for n in r["metrics"]["notes"]})
    row["notes"] = notes
    row["recording_fell"] = [r["seed"] for r in runs if r.get("recording_fell")]
    return row


def _closed_row(label: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    runs = sorted(runs, key=lambda r: r["seed"])
    row: dict[str, Any] = {"estimator": label, "seeds": [r["seed"] for r in runs]}
    ok = [r for r in runs if r["status"] == "ok"]
    trials = [r["trial"] for r in runs if "trial" in r]
    row |= {
        "runs": len(runs),
        "falls": sum(bool(t["fell"]) for t in trials),
        "fall_causes": [
            f"seed {t['seed']}: {t['fall'].get('cause', '?')}"
            + (f" {t['fall']['leg']}" if t["fall"].get("leg") else "")
            + f" at {t['fall']['time']:.1f} s"
            for t in trials
            if t["fell"] and "fall" in t
        ],
        "left_terrain": sum(bool(t["left_terrain"]) for t in trials),
        "vel_rmse": _finite_mean(np.mean(t["vel_rmse"]) for t in trials),
        "est_rmse": _finite_mean(t["est_rmse"]["mean"] for t in trials),
        "seconds": float(sum(t["seconds"] for t in trials)),
        "substituted_ticks": sum(int(t["substituted_ticks"]) for t in trials),
        "mpc_fallbacks": sum(int(t["mpc_fallbacks"]) for t in trials),
    }
    if not runs or len(ok) < len(runs):
        return row | {"status": "failed", "reason": _reasons(runs) or "no result"}
    return row | {"status": "ok"}


def _nan_last(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def _ranked(rows: list[dict[str, Any]], key: Any, reference: str | None = None) -> list[dict]:
    """Rows with ``rank`` (1 = best) by ``key``: the reference first (rank None), then the ranked
    ones, then the failures (rank None)."""
    ref = [r | {"rank": None, "reference": True} for r in rows if r["estimator"] == reference]
    rest = [r for r in rows if r["estimator"] != reference]
    good = sorted((r for r in rest if r["status"] == "ok"), key=key)
    bad = [r | {"rank": None} for r in rest if r["status"] != "ok"]
    return ref + [r | {"rank": i + 1} for i, r in enumerate(good)] + bad


def _open_key(r: dict[str, Any]) -> tuple:
    return (_nan_last(r["ate_m"]), r["estimator"])


def _closed_key(r: dict[str, Any]) -> tuple:
    return (r["falls"], _nan_last(r["vel_rmse"]), r["estimator"])


def leaderboard_doc(
    suite: Any, specs: Sequence[EstimatorSpec], results: list[dict[str, Any]], cache: Path
) -> dict[str, Any]:
    """The JSON document of a leaderboard from its per-seed ``results`` (open and closed)."""
    labels = [s.label for s in specs]
    open_labels = [s.label for s in specs if s.name != "truth"]
    ref = next((s.label for s in specs if s.name == "truth"), None)
    by: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        by.setdefault((r["scenario"], r["mode"], r["estimator"]), []).append(r)
    scenarios: dict[str, Any] = {}
    for sc in suite.scenarios:
        o = [_open_row(lb, by.get((sc.name, "open", lb), [])) for lb in open_labels]
        c = [_closed_row(lb, by.get((sc.name, "closed", lb), [])) for lb in labels]
        skipped = getattr(sc, "log", None) is not None
        scenarios[sc.name] = {
            "settings": sc.as_dict(),
            "open_loop": _ranked(o, _open_key),
            "closed_loop": [] if skipped else _ranked(c, _closed_key, ref),
            **({"closed_loop_skipped": LOG_CLOSED_LOOP} if skipped else {}),
            "runs": sorted(
                (r for r in results if r["scenario"] == sc.name),
                key=lambda r: (r["mode"], r["estimator"], r["seed"]),
            ),
        }
    return {
        "schema": 1,
        "suite": suite.as_dict(),
        "estimators": [s.short() for s in specs],
        "labels": labels,
        "scenarios": scenarios,
        "overall": _overall(scenarios, open_labels, labels, ref),
        "versions": versions_doc(),
    }


def _overall(
    scenarios: dict[str, Any], open_labels: list[str], labels: list[str], ref: str | None
) -> dict[str, Any]:
    worst = len(open_labels)
    open_rows = []
    for lb in open_labels:
        ranks, ates, failed = {}, {}, []
        for name, sc in scenarios.items():
            row = next(r for r in sc["open_loop"] if r["estimator"] == lb)
            ranks[name] = row["rank"] if row["rank"] is not None else worst
            ates[name] = row.get("ate_m", float("nan"))
            if row["status"] != "ok":
                failed.append(name)
        open_rows.append(
            {
                "estimator": lb,
                "status": "ok",
                "mean_rank": _finite_mean(ranks.values()),
                "mean_ate_m": _finite_mean(ates.values()),
                "ate_m": ates,
                "ranks": ranks,
                "failed_scenarios": failed,
            }
        )
    closed_rows = []
    closed = {n: sc for n, sc in scenarios.items() if "closed_loop_skipped" not in sc}
    for lb in labels:
        rows = [
            next(r for r in sc["closed_loop"] if r["estimator"] == lb) for sc in closed.values()
        ]
        closed_rows.append(
            {
                "estimator": lb,
                "status": "ok",
                "runs": sum(r["runs"] for r in rows),
                "falls": sum(r["falls"] for r in rows),
                "left_terrain": sum(r["left_terrain"] for r in rows),
                "vel_rmse": _finite_mean(r["vel_rmse"] for r in rows),
                "est_rmse": _finite_mean(r["est_rmse"] for r in rows),
                "failed_scenarios": [
                    n
                    for n, sc, r in zip(closed, closed.values(), rows, strict=True)
                    if r["status"] != "ok"
                ],
            }
        )
    return {
        "open_loop": _ranked(
            open_rows,
            lambda r: (_nan_last(r["mean_rank"]), _nan_last(r["mean_ate_m"]), r["estimator"]),
        ),
        "closed_loop": _ranked(
            closed_rows,
            lambda r: (
                len(r["failed_scenarios"]),
                r["falls"],
                _nan_last(r["vel_rmse"]),
                r["estimator"],
            ),
            ref,
        ),
    }


# -- markdown ----------------------------------------------------------------------------------
def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "—"
    v = float(v)
    return "nan" if not math.isfinite(v) else f"{v:.{digits}f}"


def _rank(r: dict[str, Any]) -> str:
    if r.get("reference"):
        return "ref"
    return "—" if r["rank"] is None else str(r["rank"])


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(row) + " |" for row in rows]


def _failed(r: dict[str, Any], width: int) -> list[str]:
    reason = str(r.get("reason", "")).replace("|", "/")
    return [_rank(r), r["estimator"], f"**failed**: {reason}"] + [""] * (width - 3)


def _open_table(rows: list[dict[str, Any]]) -> list[str]:
    header = [
        "rank",
        "estimator",
        "ATE m",
        "± (seeds)",
        "ATE aligned m",
        "RPE 1 m",
        "RPE 5 m",
        "drift h %",
        "drift v %",
        "RMSE mean",
        "distance m",
    ]
    body = []
    for r in rows:
        if r["status"] != "ok":
            body.append(_failed(r, len(header)))
            continue
        body.append(
            [
                _rank(r),
                r["estimator"],
                _f(r["ate_m"]),
                _f(r["ate_std_m"]),
                _f(r["ate_aligned_m"]),
                _f(r["rpe_1m"]),
                _f(r["rpe_5m"]),
                _f(r["drift_h_pct"], 2),
                _f(r["drift_v_pct"], 2),
                _f(r["rmse"]["mean"]),
                _f(r["distance_h_m"], 1),
            ]
        )
    return _table(header, body)


# the closed-loop tables' columns before their last (fall causes, or failed scenarios)
_CLOSED_COLUMNS = ("rank", "estimator", "falls", "left terrain", "vel RMSE", "est RMSE mean")


def _closed_table(rows: list[dict[str, Any]]) -> list[str]:
    header = [*_CLOSED_COLUMNS, "fall causes"]
    body = []
    for r in rows:
        cells = _closed_cells(r, "; ".join(r["fall_causes"]) or "—")
        if r["status"] != "ok":
            cells[-1] = f"**failed**: {str(r['reason']).replace('|', '/')}"
        body.append(cells)
    return _table(header, body)


def _closed_cells(r: dict[str, Any], last: str) -> list[str]:
    """A closed-loop row's cells: rank, estimator, falls, left terrain, the two RMSEs, ``last``."""
    return [
        _rank(r),
        r["estimator"],
        f"{r['falls']}/{r['runs']}",
        str(r["left_terrain"]),
        _f(r["vel_rmse"]),
        _f(r["est_rmse"]),
        last,
    ]


def _overall_tables(doc: dict[str, Any]) -> list[str]:
    names = list(doc["scenarios"])
    o, c = doc["overall"]["open_loop"], doc["overall"]["closed_loop"]
    lines = [
        "## Overall",
        "",
        "Open loop (every estimator on the same recorded inputs), ranked "
        "by the mean of its ranks over the scenarios (ATE unaligned; a failure counts as "
        "the last rank); ATE in m per scenario, mean over the seeds:",
        "",
    ]
    header = ["rank", "estimator", "mean rank", "mean ATE m", *names, "failed in"]
    body = [
        [
            _rank(r),
            r["estimator"],
            _f(r["mean_rank"], 2),
            _f(r["mean_ate_m"]),
            *(_f(r["ate_m"][n]) for n in names),
            ", ".join(r["failed_scenarios"]) or "—",
        ]
        for r in o
    ]
    lines += _table(header, body)
    lines += [
        "",
        "Closed loop (the estimate feeds the MPC), ranked by failures, falls, then "
        "the velocity-tracking RMSE (mean of vx, vy, yaw rate; m/s, rad/s):",
        "",
    ]
    skipped = [n for n, sc in doc["scenarios"].items() if "closed_loop_skipped" in sc]
    if skipped:
        lines[-2] = lines[-2][:-1] + (
            f"; without the log scenarios {', '.join(skipped)} (the closed loop is impossible "
            "on a log):"
        )
    header = [*_CLOSED_COLUMNS, "failed in"]
    body = [_closed_cells(r, ", ".join(r["failed_scenarios"]) or "—") for r in c]
    return lines + _table(header, body)


def _what(settings: dict[str, Any]) -> str:
    if settings.get("log"):
        return f"imported log {settings['log']}; {settings['duration']:g} s replayed"
    parts = [
        f"terrain {settings['terrain']}",
        f"{settings['duration']:g} s",
        f"seeds {','.join(map(str, settings['seeds']))}",
        f"commands {settings['commands']['mode']}",
    ]
    for key in ("disturbances", "faults"):
        if settings[key]:
            parts.append(f"{key} " + ", ".join(f"{k}={v}" for k, v in settings[key].items()))
    return "; ".join(parts)


def leaderboard_markdown(doc: dict[str, Any]) -> list[str]:
    """``leaderboard.md``'s lines (with the plots ``doc["plots"]`` lists)."""
    s, run = doc["suite"], doc.get("run", {})
    plots = set(doc.get("plots", []))
    lines = [
        f"# Leaderboard: suite {s['name']}, version {s['version']}",
        "",
        f"Estimators: {', '.join(doc['estimators'])}. Robot: {s['robot'] or 'built-in'}. "
        + (f"Selection: {s['selection']}. " if s["selection"] else "")
        + (
            f"Code {run['code']}"
            + (
                f" (cached results also from {', '.join(run['cached_code'])})"
                if run.get("cached_code")
                else ""
            )
            + ". "
            if run.get("code")
            else ""
        )
        + (
            f"Wall time {run['wall_seconds']:.0f} s on {run['workers']} workers "
            f"({run['results_run']} results run, {run['results_cached']} from the cache)."
            if run
            else ""
        ),
        "",
        "Open loop: each estimator replays the inputs recorded with the truth fed to the MPC, "
        "from the true first state; ATE/RPE/drift as in docs/metrics.md (ATE unaligned ranks). "
        "Closed loop: the estimate feeds the MPC (truth: the reference row)."
        + (
            " A log scenario (an imported robot log) is replayed from its own inputs and truth, "
            "open loop only."
            if any("closed_loop_skipped" in sc for sc in doc["scenarios"].values())
            else ""
        ),
        "",
    ]
    if "plots/ate.png" in plots:
        lines += ["![ATE per scenario](plots/ate.png)", ""]
    lines += _overall_tables(doc)
    for name, sc in doc["scenarios"].items():
        st = sc["settings"]
        lines += [
            "",
            f"## {name}",
            "",
            f"{st['description']} ({_what(st)})".strip(),
            "",
            "Open loop:",
            "",
        ]
        lines += _open_table(sc["open_loop"])
        fell = sorted({seed for r in sc["open_loop"] for seed in r.get("recording_fell", [])})
        if fell:
            lines += ["", f"The recording (truth fed to the MPC) fell in seed(s) "
                      f"{', '.join(map(str, fell))}: those replays end at the fall."]  # fmt: skip
        lines += ["", "Closed loop:", ""]
        if "closed_loop_skipped" in sc:
            lines.append(sc["closed_loop_skipped"][0].upper() + sc["closed_loop_skipped"][1:] + ".")
        else:
            lines += _closed_table(sc["closed_loop"])
        if f"plots/{name}.png" in plots:
            lines += ["", f"![{name}](plots/{name}.png)"]
    return lines


# -- plots -------------------------------------------------------------------------------------
def _plot_scenario(path: Path, name: str, doc: dict[str, Any], cache: Path) -> bool:
    from optistate_env.plotting import label_colours, pyplot

    sc = doc["scenarios"][name]
    seed = sc["settings"]["seeds"][0]
    runs = [
        r
        for r in sc["runs"]
        if r["mode"] == "open" and r["seed"] == seed and r["status"] == "ok" and r.get("trace")
    ]
    traces = {}
    for r in runs:
        p = cache / "traces" / r["trace"]
        if p.is_file():
            with np.load(p) as z:
                traces[r["estimator"]] = {k: z[k] for k in z.files}
    if not traces:
        return False
    plt = pyplot()
    colours = label_colours(doc["labels"])
    fig, (top, drift, err) = plt.subplots(1, 3, figsize=(15, 4.5))
    first = next(iter(traces.values()))
    top.plot(first["true_r"][:, 0], first["true_r"][:, 1], "k-", lw=2.0, label="truth")
    for lb, tr in traces.items():
        e = tr["est_r"] - tr["true_r"]
        top.plot(tr["est_r"][:, 0], tr["est_r"][:, 1], color=colours[lb], lw=1.0, label=lb)
        drift.plot(tr["distance_h"], np.hypot(e[:, 0], e[:, 1]), color=colours[lb], label=lb)
        err.plot(tr["time"], np.linalg.norm(e, axis=1), color=colours[lb], label=lb)
    top.set(xlabel="x (m)", ylabel="y (m)", title=f"{name}, seed {seed}: top-down")
    top.set_aspect("equal", adjustable="datalim")
    drift.set(
        xlabel="horizontal distance travelled (m)",
        ylabel="horizontal error (m)",
        title="drift over distance",
    )
    err.set(xlabel="time (s)", ylabel="‖r̂ − r‖ (m)", title="position error over time")
    for ax in (top, drift, err):
        ax.grid(alpha=0.3)
    top.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


def _plot_overall(path: Path, doc: dict[str, Any]) -> bool:
    from optistate_env.plotting import label_colours, pyplot

    rows = [r for r in doc["overall"]["open_loop"]]
    names = list(doc["scenarios"])
    if not rows or not names:
        return False
    plt = pyplot()
    colours = label_colours(doc["labels"])
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names)), 4))
    width = 0.8 / len(rows)
    x = np.arange(len(names))
    for i, r in enumerate(rows):
        ate = [r["ate_m"][n] for n in names]
        ax.bar(x + i * width, ate, width, color=colours[r["estimator"]], label=r["estimator"])
    ax.set_xticks(x + 0.4 - width / 2, names, rotation=30, ha="right")
    ax.set(ylabel="ATE (m), mean over seeds", title="open loop: ATE per scenario")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


def write_leaderboard(out: Path, doc: dict[str, Any], cache: Path, plots: bool = True) -> None:
    """``leaderboard.json``, ``leaderboard.md`` and (``plots``) ``plots/<scenario>.png`` (seed
    of the scenario's first seed: top-down, drift over distance, error over time) and
    ``plots/ate.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    made = []
    if plots:
        (out / "plots").mkdir(exist_ok=True)
        made = [
            n for n in doc["scenarios"] if _plot_scenario(out / "plots" / f"{n}.png", n, doc, cache)
        ]
        if _plot_overall(out / "plots" / "ate.png", doc):
            made.append("ate")
    doc["plots"] = [f"plots/{n}.png" for n in made]
    write_json(out / "leaderboard.json", doc)
    (out / "leaderboard.md").write_text("\n".join(leaderboard_markdown(doc)) + "\n")
