"""The study's ``report.md`` and ``metrics.json``.

``metrics.json`` keys (stable, documented in ``docs/study.md``)::

    {"profile": str, "seed": int,
     "heldout": <heldout.json: rmse / improvement_over_kf_pct / improvement_over_baseline_pct /
                 mu / ticks>,
     "closed_loop": {estimator: {terrain: {falls, trials, seconds, vel_rmse, est_rmse}}},
     "models": {"paper" | "best_base" | "dagger": {label, variant, base, checkpoint, trained}},
     "base_choice": {base, rmse: {filter: {component, "mean"}}, trajectories, ticks},
     "dataset": {trajectories, ticks, frames, falls},
     "stage_seconds": {stage: s},
     "versions": {"running": {package: version}, "untested": [[package, tested, running]]}}
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from optistate_env.conventions import STATE_NAMES
from optistate_env.versions import mismatches, running_versions

__all__ = [
    "dagger_section",
    "heldout_section",
    "models_section",
    "versions_doc",
    "versions_section",
    "write_heldout_report",
    "write_report",
]


def _fmt(v: float) -> str:
    return f"{v:.4f}" if abs(v) < 100 else f"{v:.1f}"


def _rmse_table(rmse: dict[str, Any], where: str = "all") -> list[str]:
    cols = [*STATE_NAMES, "mean"]
    lines = ["| estimator | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, by in rmse.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(by[where][c]) for c in cols) + " |")
    return lines


def _pct_table(pct: dict[str, Any]) -> list[str]:
    """Per-component % improvement, their mean (the paper's Fig. 4C average), and the
    improvement of the mean RMSE."""
    cols = list(STATE_NAMES)
    head = "| estimator | " + " | ".join(cols) + " | mean of % | of mean RMSE |"
    lines = [head, "|---" * (len(cols) + 3) + "|"]
    for name, d in pct.items():
        vals = " | ".join(f"{d[c]:.0f}" for c in cols)
        lines.append(
            f"| {name} | {vals} | {d['mean']:.0f} | {d.get('of_mean_rmse', float('nan')):.0f} |"
        )
    return lines


def _trajectory_table(table: dict[str, Any]) -> list[str]:
    """Rows: estimators; columns: ATE / RPE (1 m) / velocity RMSE for each terrain, then all."""
    wheres = list(next(iter(table.values())))
    wheres = [w for w in wheres if w != "all"] + ["all"]
    head = "| estimator | " + " | ".join(f"{w}: ATE / RPE / vel" for w in wheres) + " |"
    lines = [head, "|---" * (len(wheres) + 1) + "|"]
    for name, by in table.items():
        cells = []
        for w in wheres:
            m = by.get(w)
            cells.append("–" if m is None else
                         f"{m['ate_m']:.3f} / {m['rpe_1m']:.3f} / {m['vel_rmse']:.3f}")  # fmt: skip
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def heldout_section(heldout: dict[str, Any]) -> list[str]:
    """Markdown of a held-out evaluation (:func:`optistate_env.study.heldout.evaluate_heldout`)."""
    L: list[str] = []
    ticks = heldout.get("ticks", {})
    L += [
        "## Held-out trajectories",
        "",
        "Ticks per terrain: " + ", ".join(f"{k} {v}" for k, v in ticks.items()) + ".",
        "",
        "### RMSE per state component (Fig. 4B)",
        "",
    ]
    L += [*_rmse_table(heldout["rmse"]), ""]
    if heldout.get("trajectory"):
        L += [
            "### Trajectory measures per terrain",
            "",
            "ATE (m, no alignment), RPE over 1 m segments of the true path (m) and velocity "
            "RMSE (m/s, mean of v_x, v_y, v_z), each the mean over the terrain's held-out "
            "trajectories (`docs/metrics.md`).",
            "",
            *_trajectory_table(heldout["trajectory"]),
            "",
        ]
    for key, title in (
        ("improvement_over_kf_pct", "over the OptiState KF alone"),
        ("improvement_over_baseline_pct", "over the baseline (linear) KF"),
    ):
        if heldout.get(key):
            L += [f"### Percent RMSE improvement {title} (Fig. 4C)", ""]
            L += [*_pct_table(heldout[key]), ""]
    if heldout.get("mu"):
        L += [
            "### Predicted error μ (Fig. 5)",
            "",
            "Per component group (the mean over its three components): the reported μ "
            "(calibrated on the validation split with the base filter's σ where the checkpoint "
            "has a calibration), the network's own μ, and the bound: an oracle that knows the "
            "model's true local error level (the RMS of its errors within ±0.25 s, the tick "
            "itself left out) but not the tick's own error. Where the errors are white (lag-1 "
            "autocorrelation ~0, the angular rates) no μ ranks them better than the oracle; "
            "where they are correlated its neighbours carry the tick's error and it is no bound.",
            "",
            "| estimator | μ | Spearman(μ, abs error): θ, r, ω, v | fraction within μ: θ, r, ω, "
            "v | Spearman, mean | within, mean |",
            "|---|---|---|---|---|---|",
        ]
        for name, m in heldout["mu"].items():
            raw = (heldout.get("mu_raw") or {}).get(name)
            oracle = (heldout.get("mu_oracle") or {}).get(name)
            for kind, mm in (("reported", m), ("network", raw), ("oracle", oracle)):
                if mm is None or (kind == "network" and mm == m):
                    continue
                sp = ", ".join(f"{v:.2f}" for v in _groups(mm["spearman"]))
                wi = ", ".join(f"{v:.2f}" for v in _groups(mm["within_mu"]))
                L.append(f"| {name} | {kind} | {sp} | {wi} | {mm['spearman']['mean']:.3f} | "
                         f"{mm['within_mu']['mean']:.3f} |")  # fmt: skip
        auto = {n: o["lag1_autocorr"] for n, o in (heldout.get("mu_oracle") or {}).items()}
        if auto:
            L += ["", "The errors' lag-1 autocorrelation (θ, r, ω, v): " + "; ".join(
                f"{n} " + ", ".join(f"{v:.2f}" for v in _groups(a)) for n, a in auto.items()
            ) + "."]  # fmt: skip
        L += [""]
    for p in heldout.get("plots", []):
        L += [f"![{p}]({p})", ""]
    for terrain in ticks:
        L += [f"#### {terrain}", "", *_rmse_table(heldout["rmse"], terrain), ""]
    return L


_GROUPS = tuple(STATE_NAMES[i : i + 3] for i in range(0, 12, 3))  # θ, r, ω, v


def _groups(per_component: dict[str, float]) -> list[float]:
    """The mean of each group of :data:`_GROUPS` (θ, r, ω, v) of a per-component table."""
    return [float(np.mean([per_component[c] for c in g])) for g in _GROUPS]


def _models(study) -> dict[str, Any]:
    """The paper-faithful model and the best-base one (``choose_base``'s result)."""
    choice = study.doc["stages"].get("choose_base", {}).get("result")
    models = {"paper": {"label": "gru", "variant": "full", "base": "optistate_kf",
                        "checkpoint": "gru/full/best.pt", "trained": True}}  # fmt: skip
    if choice:
        models["best_base"] = {"label": choice["label"], "variant": choice["variant"],
                               "base": choice["base"], "trained": choice["trained"],
                               "checkpoint": f"gru/{choice['gru']}/best.pt"}  # fmt: skip
    dag = study.doc["stages"].get("dagger", {}).get("result") or {}
    if "label" in dag:
        # the base the evaluation read from the checkpoint (the rounds run over choose_base's
        # filter since 011b6f1, over the paper's KF before)
        bases = (study.doc["stages"].get("evaluate", {}).get("result") or {}).get("base", {})
        models["dagger"] = {"label": dag["label"], "variant": "no_vision",
                            "base": bases.get(dag["label"], "optistate_kf"),
                            "trained": True, "checkpoint": dag["checkpoint"]}  # fmt: skip
    return models


def dagger_section(result: dict[str, Any] | None, base: str = "optistate_kf") -> list[str]:
    """Markdown: the DAgger rounds (collection policy, β, falls, held-out mean RMSE beside the
    OptiState KF's and the rounds' base filter's)."""
    if not result or "rounds" not in result:
        return []
    L = [
        "## DAgger rounds (closed-loop data aggregation)",
        "",
        "Each round collects in `ClosedLoop-v0` with the previous round's model feeding the MPC "
        "(mixed with the truth by β), then trains a no-vision GRU from scratch on the whole "
        "aggregate; held out on the study's held-out seeds (collected without depth).",
        "",
        "| round | β | fed by | trajectories | falls | aggregate ticks | held-out mean RMSE "
        "(GRU / OptiState KF / the rounds' base filter) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["rounds"]:
        m = r["heldout_rmse_mean"]
        ref = f"{base} {_fmt(m[base])}" if base in m else "–"
        L.append(
            f"| {r['round']} | {r['beta']:.3g} | {r['policy']} | {len(r['trajectories'])} | "
            f"{r['falls']} | {r['aggregate']['ticks']} | {_fmt(m['gru'])} / "
            f"{_fmt(m['optistate_kf'])} / {ref} |"
        )
    return [*L, ""]


def models_section(
    models: dict[str, Any], choice: dict[str, Any] | None, heldout: dict[str, Any]
) -> list[str]:
    """Markdown: the paper-faithful model and the best-base model, each against its base filter
    on the held-out trajectories, and how the base was chosen (training split only)."""
    rmse = heldout.get("rmse", {})
    L = [
        "## The learned models and their base filters",
        "",
        "The paper-faithful model reads the paper's KF (`model.base=optistate_kf`); the "
        "best-base model reads the classical filter with the lowest mean RMSE on the training "
        "trajectories.",
        "",
        "| model | label | variant | base filter | held-out mean RMSE | base's held-out mean "
        "RMSE | mean of model / base per component | components better |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind, m in models.items():
        name = {"paper": "paper-faithful", "best_base": "best base"}.get(kind, kind)
        mine, ref = rmse.get(m["label"], {}).get("all"), rmse.get(m["base"], {}).get("all")
        if mine is None or ref is None:
            L.append(f"| {name} | {m['label']} | {m['variant']} | {m['base']} | – | – | – | – |")
            continue
        ratios = [mine[c] / max(ref[c], 1e-12) for c in STATE_NAMES]
        better = sum(r < 1.0 for r in ratios)
        L.append(
            f"| {name} | {m['label']} | {m['variant']} | {m['base']} | {_fmt(mine['mean'])} | "
            f"{_fmt(ref['mean'])} | {sum(ratios) / len(ratios):.3f} | {better} / 12 |"
        )
    L.append("")
    if choice:
        L += [
            f"Base chosen on the training split only ({len(choice['trajectories'])} "
            f"trajectories, {choice['ticks']} ticks, every tick; the held-out ones never "
            f"enter): **{choice['base']}**"
            + (
                f", so the best-base model is the paper's `{choice['variant']}` model "
                f"(`{choice['label']}`), not trained twice."
                if not choice["trained"]
                else f"; the `{choice['variant']}` model over it is `{choice['label']}`."
            ),
            "",
            "| filter | training-split mean RMSE |",
            "|---|---|",
        ]
        for b, r in choice["rmse"].items():
            mark = " (chosen)" if b == choice["base"] else ""
            L.append(f"| {b}{mark} | {_fmt(r['mean'])} |")
        L.append("")
    return L


def versions_doc() -> dict[str, Any]:
    """The running version of every package of the tested set, and those that differ."""
    return {"running": running_versions(), "untested": [list(m) for m in mismatches()]}


def versions_section(doc: dict[str, Any]) -> list[str]:
    """Markdown: which versions ran, and whether they are the tested set."""
    untested = doc["untested"]
    verdict = (
        "all packages at the tested versions (`optistate_env/constraints.txt`)."
        if not untested
        else "**differs from the tested set** in "
        + ", ".join(f"{n} {r or 'missing'} (tested {t})" for n, t, r in untested)
        + ": figures may differ in their last digits."
    )
    listing = ", ".join(f"{k} {v}" for k, v in doc["running"].items() if v is not None)
    return ["## Versions", "", f"This run: {verdict}", "", listing, ""]


def write_heldout_report(out, metrics: dict[str, Any], config: dict[str, Any]) -> None:
    """``report.md`` and ``metrics.json`` of ``optistate evaluate dataset=...``."""
    versions = versions_doc()
    doc = {
        "heldout": {k: v for k, v in metrics.items() if k != "plots"},
        "config": config,
        "versions": versions,
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=1))
    L = ["# Held-out evaluation", "", f"Config: `{json.dumps(config)}`", ""]
    L += heldout_section(metrics) + versions_section(versions)
    (out / "report.md").write_text("\n".join(L))


def write_report(study) -> dict[str, Any]:
    """Gather the stages' results into ``metrics.json`` and ``report.md`` in the study folder."""
    out = study.out
    st = study.doc["stages"]
    heldout = st.get("evaluate", {}).get("result", {})
    closed = st.get("closed_loop", {}).get("result", {})
    metrics = {
        "profile": study.doc["profile"],
        "seed": study.doc["settings"]["seed"],
        "heldout": {k: v for k, v in heldout.items() if k != "plots"},
        "closed_loop": closed,
        "models": _models(study),
        "base_choice": st.get("choose_base", {}).get("result"),
        "dataset": st.get("collect", {}).get("result", {}),
        "stage_seconds": {k: v["seconds"] for k, v in st.items()},
        "versions": versions_doc(),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    total = sum(metrics["stage_seconds"].values())
    L = [f"# OptiState study in simulation — profile `{metrics['profile']}`", ""]
    d = metrics["dataset"]
    L += [
        f"Dataset: {d.get('trajectories')} trajectories, {d.get('ticks')} ticks (5 ms), "
        f"{d.get('frames')} depth frames; {d.get('falls')} trajectories ended in a fall. "
        f"Stages took {total / 60:.1f} min on this machine: "
        + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["stage_seconds"].items())
        + ".",
        "",
    ]
    v = st.get("collect_validation", {}).get("result") or {}
    if "trajectories" in v:  # the GRUs' validation split is a dataset of its own
        L += [f"Validation: {v['trajectories']} trajectories, {v.get('ticks')} ticks, drawn as "
              "the held-out ones from seeds of their own: the GRUs stop and calibrate μ on "
              "them, and every trajectory of the dataset trains.", ""]  # fmt: skip
    L += models_section(metrics["models"], metrics["base_choice"], heldout)
    dag_base = metrics["models"].get("dagger", {}).get("base", "optistate_kf")
    L += dagger_section(st.get("dagger", {}).get("result"), dag_base)
    if heldout:
        L += heldout_section(heldout)
    if closed:
        L += ["## Closed loop: each estimator feeding the MPC", ""]
        L += [*(out / "closed_loop.md").read_text().splitlines(), "", "![](closed_loop.png)", ""]
    gifs = st.get("video", {}).get("result", [])
    if gifs:
        L += ["## The robot", ""] + [f"![{g}]({g})" for g in gifs] + [""]
    L += versions_section(metrics["versions"])
    (out / "report.md").write_text("\n".join(L))
    return {"report": "report.md", "metrics": "metrics.json"}
