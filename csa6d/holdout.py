"""Per-frame accuracy of a pose checkpoint (and optionally a segmentation checkpoint) on a
held-out recording with ground truth — no tracking.

    csa6d holdout --checkpoint models/demo/csa6d-small.pt --seg models/demo/seg-small.pt \
        --recording heldout.mcap

For every frame and every ground-truth object of the model's catalogue whose label has at
least ``min_pixels`` pixels (the pipeline's segment-stage rule), the pose is estimated from

* the ground-truth mask (table "gt masks"), and
* with ``seg_checkpoint``, the predicted mask of that object (table "predicted masks"; an
  object the segmentation misses, or that ends with fewer than ``min_pixels`` pixels,
  counts as a missing estimate, distance inf).

Distances: ADD-S and ADD(S) (ADD-S for objects whose catalogue symmetry is not "none");
AUCs are the YCB-Video VOCap AUC up to 0.1 m (evaluation.metrics.vocap_auc), "<2cm" the share
of ADD-S below 2 cm, all in percent; the "All" row pools every instance. Segmentation:
per-class IoU over all frames and their mean over the objects.
"""
from __future__ import annotations

import os
import time
from typing import Optional

import numpy as np

from evaluation import metrics as M

__all__ = ["evaluate_recording", "table_rows", "format_holdout"]


def evaluate_recording(checkpoint: str, recording, seg_checkpoint: Optional[str] = None, max_frames: int = 0,
                       refine_iterations: Optional[int] = None, min_pixels: int = 50, device: str = "cpu",
                       seed: int = 0, progress: bool = True, icp: Optional[dict] = None,
                       groups: Optional[dict] = None, hypotheses: int = 1, verify: Optional[dict] = None,
                       regions: Optional[dict] = None, known_objects: bool = False) -> dict:
    """Run the evaluation over one recording or a list of them (pooled); returns a JSON-able
    dict (see :func:`format_holdout`). ``icp``:
    fitting.config.RefineConfig keys (as ``estimate.icp_refine`` of the pipeline); when
    given, every table is also computed after ICP refinement against the masked depth.
    ``verify``: fitting.config.VerifyConfig keys (as ``estimate.verify``); when given (with
    ``icp``), the ICP tables come from the verification search over the network's hypotheses
    and the principal-axis flips (:func:`fitting.verify.verify_pose`) instead. ``regions``:
    :class:`csa6d.regions.RegionConfig` keys; when given (and enabled), the predicted masks are
    depth regions classified by the network (:func:`csa6d.regions.region_labels`), as the
    segment stage's ``segment.regions``. ``known_objects``: the predicted masks may only name
    the objects of the frame's ground truth (BOP's localisation of known instances; the
    pipeline's ``segment.objects``)."""
    refine = vcfg = None
    if icp is not None:
        import dataclasses
        from fitting.config import RefineConfig, VerifyConfig
        from fitting.search import settle
        rcfg = RefineConfig.from_dict({**icp, "enabled": True}, "icp")
        vcfg = VerifyConfig.from_dict({**(verify or {}), "enabled": verify is not None}, "verify")

        def refine(results, f, masks):
            """The ICP tables: the estimates settled against the depth as the estimate stage does
            (fitting.search.settle), on copies (the network's own poses make the other tables)."""
            copies = [dataclasses.replace(r) for r in results]
            settle(copies, f.depth, f.K, masks, points.get, vcfg, rcfg, hypotheses, rgb=np.asarray(f.rgb),
                   colours_of=lambda n: colour_of.get(n, (None, None)))
            return {r.name: r.T_cam_obj for r in copies}
    from recordings.reader import open_recording
    from .inference import Estimator
    kw = {} if refine_iterations is None else {"refine_iterations": refine_iterations}
    est = Estimator.from_checkpoint(checkpoint, device=device, min_pixels=min_pixels, seed=seed,
                                    hypotheses=hypotheses, **kw)

    def verified(results, f, masks):
        """With hypotheses > 1: per object the hypothesis fitting the depth best (as the pipeline)."""
        if hypotheses <= 1 or verify is not None:
            return results
        from fitting.refine import keep_best_fitting
        keep_best_fitting(results, np.asarray(f.depth, np.float32), f.K, masks, points.get)
        return results
    seg = regcfg = None
    if seg_checkpoint:
        from .segmentation import Segmenter
        seg = Segmenter.from_checkpoint(seg_checkpoint, device=device)
        if regions is not None:
            from .regions import RegionConfig
            regcfg = RegionConfig(**regions)
            regcfg = regcfg if regcfg.enabled else None
    points = {o.name: np.asarray(o.points, np.float64) for o in est.catalogue}
    colour_of: dict = {}        # name -> coloured model points of the recording's catalogue (verification)
    colour_cats: set = set()
    extents_of: dict = {}       # id(catalogue) -> (principal extents, resting heights) of the segmentation's classes
    symmetric = {o.name: o.symmetry.symmetric for o in est.catalogue}
    rows = {"gt": [], "seg": [], "gt_icp": [], "seg_icp": []}
    n_seg = len(seg.names) + 1 if seg else 0
    cm = np.zeros((n_seg, n_seg), np.int64) if seg else None
    times = {"estimate_gt_ms": [], "icp_ms": [], "segment_ms": [], "estimate_seg_ms": []}
    n_frames = 0
    paths = [recording] if isinstance(recording, (str, os.PathLike)) else list(recording)

    def all_frames():
        for path in paths:
            with open_recording(path) as rec:
                if rec.catalogue is None:
                    raise SystemExit(f"{path}: no catalogue")
                for f in rec.frames():
                    yield rec.catalogue, f

    frames = all_frames()
    if progress:
        from tqdm import tqdm
        frames = tqdm(frames, desc="holdout", unit="frame", leave=False)
    for cat, f in frames:
        if max_frames and n_frames >= max_frames:
            break
        if vcfg is not None and vcfg.enabled and id(cat) not in colour_cats:     # each recording's catalogue: its meshes
            from fitting.verify import coloured_points
            colour_cats.add(id(cat))
            colour_of.clear()
            colour_of.update({o.name: cp for o in cat if (cp := coloured_points(o)) is not None})
        n_frames += 1
        label = np.asarray(f.gt.label)
        gts = {}
        for o in f.gt.objects:
            if o.name not in est.slots or o.name in gts or o.name not in cat:
                continue
            mask = label == cat.by_name(o.name).index
            if int(mask.sum()) >= min_pixels:
                gts[o.name] = (o.T_cam_obj, mask)
        t = time.perf_counter()
        gmasks = {n: m for n, (_, m) in gts.items()}
        res = verified(est.estimate(f.rgb, f.depth, f.K, gmasks), f, gmasks) if gts else []
        times["estimate_gt_ms"].append((time.perf_counter() - t) * 1e3)
        for r in res:
            rows["gt"].append(_row(f.index, r.name, r.T_cam_obj, gts[r.name][0], points, symmetric))
        if refine is not None:
            t = time.perf_counter()
            settled = refine(res, f, gmasks)
            for r in res:
                rows["gt_icp"].append(_row(f.index, r.name, settled[r.name], gts[r.name][0], points, symmetric))
            times["icp_ms"].append((time.perf_counter() - t) * 1e3)
        if seg is not None:
            t = time.perf_counter()
            depth = np.asarray(f.depth, np.float32)
            allowed = [k for k, n in enumerate(seg.names, start=1) if n in cat
                       and (not known_objects or n in {o.name for o in f.gt.objects})]
            if regcfg is not None:
                from .regions import model_extents, model_resting_heights, region_labels
                if id(cat) not in extents_of:           # each recording's catalogue: its models' extents, heights
                    extents_of[id(cat)] = (model_extents(seg.names, cat), model_resting_heights(seg.names, cat))
                pred = region_labels(seg.probabilities(f.rgb, f.K, depth if seg.uses_depth else None), depth, f.K,
                                     extents_of[id(cat)][0], allowed, regcfg, extents_of[id(cat)][1])
            elif known_objects:
                from .regions import restricted_argmax
                pred = restricted_argmax(seg.probabilities(f.rgb, f.K, depth if seg.uses_depth else None), allowed)
            else:
                pred = seg.predict(f.rgb, f.K, depth if seg.uses_depth else None)
            times["segment_ms"].append((time.perf_counter() - t) * 1e3)
            lut = np.zeros(256, np.uint8)
            for k, n in enumerate(seg.names, start=1):
                if n in cat:
                    lut[cat.by_name(n).index] = k
            cm += M.confusion(pred, lut[label], n_seg)
            masks = {}
            for k, n in enumerate(seg.names, start=1):
                if n in gts:
                    m = pred == k
                    if int(m.sum()) >= min_pixels:
                        masks[n] = m
            t = time.perf_counter()
            res = {r.name: r for r in verified(est.estimate(f.rgb, f.depth, f.K, masks), f, masks)} if masks else {}
            times["estimate_seg_ms"].append((time.perf_counter() - t) * 1e3)
            settled = refine(list(res.values()), f, masks) if refine is not None else {}
            for n, (T_gt, _) in gts.items():
                T = res[n].T_cam_obj if n in res else None
                rows["seg"].append(_row(f.index, n, T, T_gt, points, symmetric))
                if refine is not None:
                    rows["seg_icp"].append(_row(f.index, n, settled.get(n), T_gt, points, symmetric))
    out = {"checkpoint": checkpoint, "seg_checkpoint": seg_checkpoint,
           "regions": dict(regions) if regcfg is not None else None, "known_objects": bool(known_objects), "recording": ", ".join(map(str, paths)),
           "hypotheses": hypotheses, "verify": dict(verify) if verify is not None else None,
           "frames": n_frames,
           "groups": dict(groups or {}),
           "min_pixels": min_pixels, "refine_iterations": est.refine_iterations,
           "gt": table_rows(rows["gt"], est.names, groups), "timing_ms": {k: float(np.median(v)) if v else None
                                                                   for k, v in times.items()}}
    if refine is not None:
        out["gt_icp"] = table_rows(rows["gt_icp"], est.names, groups)
        out["icp"] = dict(icp)
    if seg is not None:
        out["seg"] = table_rows(rows["seg"], est.names, groups)
        if refine is not None:
            out["seg_icp"] = table_rows(rows["seg_icp"], est.names, groups)
        iou = M.iou_from_confusion(cm)
        out["false_positive_px"] = {n: int(cm[:, k].sum()) for k, n in enumerate(["background"] + seg.names)
                                    if cm[k].sum() == 0 and cm[:, k].sum() > 0}
        out["iou"] = {n: float(iou[k]) for k, n in enumerate(["background"] + seg.names)}
        out["miou_objects"] = float(np.nanmean(iou[1:]))
    return out


def _row(frame, name, T, T_gt, points, symmetric):
    adds = M.adds(T, T_gt, points[name])
    adds_ = adds if symmetric[name] else M.add(T, T_gt, points[name])
    return {"frame": int(frame), "name": name, "adds": adds, "add_s": adds_}


def table_rows(rows: list, names: list, groups: Optional[dict] = None) -> list:
    """Per-object rows (object, n, ADD-S AUC, ADD(S) AUC, <2cm), pooled rows per ``groups``
    (label -> object names) and an "All" row."""
    out = []
    groups = dict(groups or {})
    for name in list(names) + list(groups) + ["All"]:
        members = set(groups[name]) if name in groups else None
        sel = [r for r in rows if name == "All" or r["name"] == name or (members is not None and r["name"] in members)]
        if not sel:
            continue
        a = [r["adds"] for r in sel]
        b = [r["add_s"] for r in sel]
        out.append({"object": name, "n": len(sel), "adds_auc": M.vocap_auc(a), "add_s_auc": M.vocap_auc(b),
                    "below_2cm": M.share_below(a, 0.02), "missing": int(sum(np.isinf(a)))})
    return out


def format_holdout(res: dict) -> str:
    """Markdown tables in the layout of the paper's Table 1."""
    lines = [f"held-out recording {res['recording']}: {res['frames']} frames, checkpoint {res['checkpoint']}"
             f" (refine iterations {res['refine_iterations']}, hypotheses {res.get('hypotheses', 1)})", ""]
    how = [w for w, on in (("depth regions", res.get("regions")), ("known objects", res.get("known_objects"))) if on]
    seg_title = f"predicted masks ({res.get('seg_checkpoint')}{''.join(', ' + w for w in how)})"
    for key, title in (("gt", "ground-truth masks"), ("gt_icp", "ground-truth masks + ICP"), ("seg", seg_title),
                       ("seg_icp", seg_title + " + ICP")):
        if key not in res:
            continue
        lines += [f"### {title}", "", "| object | instances | ADD-S AUC | ADD(S) AUC | ADD-S <2cm | missing |",
                  "|---|---|---|---|---|---|"]
        for r in res[key]:
            name = f"**{r['object']}**" if r["object"] == "All" or r["object"] in res.get("groups", {}) else r["object"]
            lines.append(f"| {name} | {r['n']} | {r['adds_auc']:.1f} | {r['add_s_auc']:.1f} | {r['below_2cm']:.1f} | "
                         f"{r['missing']} |")
        lines.append("")
    if "iou" in res:
        lines += ["### segmentation IoU", "", "| class | IoU |", "|---|---|"]
        lines += [f"| {n} | {v:.3f} |" for n, v in res["iou"].items() if v == v]
        lines += [f"| **mean (objects present)** | {res['miou_objects']:.3f} |", ""]
        if res.get("false_positive_px"):
            lines += ["pixels predicted as objects absent from the recording: " +
                      ", ".join(f"{n} {v}" for n, v in res["false_positive_px"].items()), ""]
    t = res.get("timing_ms", {})
    lines.append("median ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in t.items() if v is not None))
    return "\n".join(lines)
