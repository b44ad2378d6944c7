"""The evaluation's reports: markdown tables (the paper's Table 1 layout, then temporal stability)
and the ``--json`` form, from :func:`evaluation.summary.report`'s numbers."""
from __future__ import annotations

import math

import numpy as np

from .summary import SOURCES

__all__ = ["format_report", "json_report"]


def _f(v, nd=1) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def format_report(r: dict) -> str:
    """Markdown tables: accuracy in the layout of the paper's Table 1, then temporal stability."""
    srcs = [s for s in SOURCES if s in r.get("all", {})]
    lines = ["### Per-frame accuracy (YCB-Video AUC, 0.1 m)", ""]
    head = "| object | " + " | ".join(f"{s} ADD-S | {s} ADD(S) | {s} <2cm" for s in srcs[:2]) + \
        " | missed (" + " / ".join(srcs[:2]) + ") | false (" + " / ".join(srcs[:2]) + ") |"
    lines += [head, "|" + "---|" * (3 + 3 * len(srcs[:2]))]
    names = [k for k in r if not k.startswith("_") and k != "all"] + ["all"]
    for n in names:
        cells = []
        for s in srcs[:2]:
            m = r[n].get(s, {})
            cells += [_f(m.get("adds_auc")), _f(m.get("add_or_adds_auc")), _f(m.get("below_2cm"))]
        miss = " / ".join(str(r[n].get(s, {}).get("missed", 0)) + " of " + str(r[n].get(s, {}).get("instances", 0))
                          for s in srcs[:2])
        false = " / ".join(str(r[n].get(s, {}).get("false", 0)) + " of " + str(r[n].get(s, {}).get("reported", 0))
                           for s in srcs[:2])
        lines.append(f"| {'**All**' if n == 'all' else n} | " + " | ".join(cells) + f" | {miss} | {false} |")
    lines += ["", "### Temporal stability (all instances)", "",
              "| trajectory | jitter t RMS / median / p95 (mm) | jitter R RMS / median / p95 (deg) | accel err RMS (mm/frame²) | lag (frames) | world spread (mm / deg) |",
              "|---|---|---|---|---|---|"]
    for s in srcs:
        m = r["all"][s]
        lines.append(f"| {s} | {_f(m['jitter_t_rms_mm'], 2)} / {_f(m['jitter_t_median_mm'], 2)} / {_f(m['jitter_t_p95_mm'], 2)} "
                     f"| {_f(m['jitter_r_rms_deg'], 2)} / {_f(m['jitter_r_median_deg'], 2)} / {_f(m['jitter_r_p95_deg'], 2)} "
                     f"| {_f(m['accel_err_rms_mm'], 2)} | {_f(m['lag_frames'], 2)} "
                     f"| {_f(m['world_spread_mm'], 2)} / {_f(m['world_spread_deg'], 2)} |")
    lines += ["", "Jitter with each object's constant offset taken out (RMS, mm / deg; a steady pose turned by a "
              "constant angle has an RPE of about that angle x the camera's motion): " + ", ".join(
                  f"{s} {_f(r['all'][s].get('jitter_t_offset_free_rms_mm'), 2)} / "
                  f"{_f(r['all'][s].get('jitter_r_offset_free_rms_deg'), 2)}" for s in srcs)]
    lines += ["", "missed: ground-truth instances without a result of their class; false: results no ground-truth "
              "instance takes (a class not in the frame, or more of it than the frame holds), of all reported",
              "", f"ADD(S) symmetric objects: {', '.join(r.get('_symmetric', [])) or 'none'}"]
    return "\n".join(lines)


def json_report(r: dict) -> dict:
    """The --json form: only finite numbers (NaN becomes null), no raw curves."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if not k.startswith("_")}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, (np.floating, np.integer)):
            return clean(v.item())
        return v
    out = clean(r)
    out["symmetric"] = r.get("_symmetric", [])
    return out
